#!/usr/bin/env bash
# The compose deployment for real, under podman: build the images (cached between runs; the base
# image from Debian packages), bring up postgres, redis, the server, two workers and the viewer from
# docker-compose.yml (+ docker/compose.smoke.yml), create a user, upload and ingest scans, train a
# two-member ensemble with one member on each worker, kill one worker mid-training and check that
# the other finishes its member, read a prediction layer and the viewer page through the published
# ports, tear everything down. Exits 0 with one summary line last; tears down on failure too.
#   scripts/compose-smoke.sh            (make compose-smoke)
# Needs root, podman, mmdebstrap and podman-compose (pip install podman-compose). Settings:
#   SERVER_PORT, VIEWER_PORT   published ports (18000, 18080: beside a development server's)
#   SMOKE_TORCH, SMOKE_TORCH_INDEX_URL   the image's TORCH_SPEC and TORCH_INDEX_URL (default: torch
#                              2.14.1 and torchvision 0.29.1 from PyPI; see docs/deploy.md)
#   KEEP_IMAGES=0              also remove the images at the end (default: kept, the cache)
set -euo pipefail
cd "$(dirname "$0")/.."
t_start=$(date +%s)
stamp() { echo "compose-smoke: $(date -u +%H:%M:%S) $*" >&2; }
die() { echo "compose-smoke: $*" >&2; exit 2; }  # cannot run here
fail() { echo "compose-smoke: $*" >&2; exit 1; } # ran, and a step did not do what it should

[ "$(id -u)" = 0 ] || die "run as root (rootful podman; the scratch data folder is given to uid 10001)"
for tool in podman mmdebstrap; do command -v "$tool" >/dev/null || die "$tool not found (apt-get install $tool)"; done
compose_bin=$(command -v podman-compose || true)
[ -n "$compose_bin" ] || [ ! -x .venv/bin/podman-compose ] || compose_bin=.venv/bin/podman-compose
[ -n "$compose_bin" ] || die "podman-compose not found (pip install podman-compose)"
PY=python3
[ ! -x .venv/bin/python ] || PY=.venv/bin/python

work=$(mktemp -d -t spherelabel-smoke.XXXXXX)
# runc and cgroupfs: crun and the systemd cgroup manager fail where there is no systemd (containers).
if [ -z "${CONTAINERS_CONF:-}" ]; then
  export CONTAINERS_CONF=$work/containers.conf
  printf '[containers]\ndefault_ulimits = []\n[engine]\nruntime = "runc"\ncgroup_manager = "cgroupfs"\nevents_logger = "file"\n' >"$CONTAINERS_CONF"
fi
project=spherelabel-smoke
export SERVER_PORT=${SERVER_PORT:-18000} VIEWER_PORT=${VIEWER_PORT:-18080}
export SPHERELABEL_IMAGE=localhost/spherelabel:latest
export POSTGRES_IMAGE=localhost/spherelabel-postgres:15 REDIS_IMAGE=localhost/spherelabel-redis:7
export VIEWER_PROJECT=smoke-$(date +%s)
export DATA_VOLUME=$work/data # a bind mount, as an NFS mount would be given on several machines
compose=("$compose_bin" --in-pod false -p "$project" -f docker-compose.yml -f docker/compose.smoke.yml)
base=localhost/debian-base:bookworm
ctr() { echo "${project}_$1_1"; }

teardown() { # by label: compose down knows one worker only (the scale is not part of the files)
  local label=com.docker.compose.project=$project
  podman ps -a -q --filter "label=$label" | xargs -r podman rm -f -t 5 >/dev/null 2>&1 || true
  podman volume ls -q --filter "label=$label" | xargs -r podman volume rm -f >/dev/null 2>&1 || true
  podman network ls -q --filter "label=$label" | xargs -r podman network rm -f >/dev/null 2>&1 || true
}
cleanup() {
  rc=$?
  if [ "$rc" != 0 ]; then
    for name in server worker; do
      echo "--- $name log (tail)" >&2
      podman logs --tail 30 "$(ctr "$name")" >&2 2>/dev/null || true
    done
  fi
  teardown
  if [ "${KEEP_IMAGES:-1}" = 0 ]; then
    podman rmi -f "$SPHERELABEL_IMAGE" "$POSTGRES_IMAGE" "$REDIS_IMAGE" >/dev/null 2>&1 || true
  fi
  rm -rf "$work"
  exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

# --- images
stamp "building images"
t0=$(date +%s)
nice -n 10 scripts/build-base-image.sh "$base" >&2
# the CA bundle this machine's pip trusts (a TLS-intercepting proxy's): PIP_CERT, pip's own
# setting, else the system bundle
cert=${PIP_CERT:-$("$PY" -m pip config list 2>/dev/null | sed -n "s/^global\.cert='\(.*\)'$/\1/p")}
cert=${cert:-/etc/ssl/certs/ca-certificates.crt}
[ -z "$cert" ] || [ ! -f "$cert" ] || cmp -s "$cert" docker/local/ca.crt || cp "$cert" docker/local/ca.crt
before=$(podman image inspect --format '{{.Id}}' "$SPHERELABEL_IMAGE" 2>/dev/null || true)
build=(nice -n 10 podman build --network host --build-arg BASE_IMAGE="$base" -q)
"${build[@]}" --build-arg TORCH_INDEX_URL="${SMOKE_TORCH_INDEX_URL:-}" \
  --build-arg TORCH_SPEC="${SMOKE_TORCH:-torch==2.14.1 torchvision==0.29.1}" -t "$SPHERELABEL_IMAGE" . >/dev/null
"${build[@]}" -f docker/postgres.Dockerfile -t "$POSTGRES_IMAGE" . >/dev/null
"${build[@]}" -f docker/redis.Dockerfile -t "$REDIS_IMAGE" . >/dev/null
build_s=$(($(date +%s) - t0))
# the image a rebuild replaced (gigabytes; the build cache's layers stay)
[ -z "$before" ] || [ "$before" = "$(podman image inspect --format '{{.Id}}' "$SPHERELABEL_IMAGE")" ] \
  || podman rmi "$before" >/dev/null 2>&1 || true
size_mb=$(($(podman image inspect --format '{{.Size}}' "$SPHERELABEL_IMAGE") / 1000000))

# --- anchor: one synthetic scan projected in a fresh container (numba's cache built with the image)
# and on this machine's own install (its cache warm), same run
"$PY" -m app.main synth --out "$work/scans" --scans 3 --format ply --step 1 >/dev/null
scan=$(cd "$work/scans" && ls ./*.ply | head -1)
t0=$(date +%s.%N)
podman run --rm -v "$work/scans:/scans:ro" "$SPHERELABEL_IMAGE" \
  spherelabel project "/scans/$scan" --out /tmp/anchor --no-previews >/dev/null
t1=$(date +%s.%N)
"$PY" -m app.main project "$work/scans/$scan" --out "$work/anchor" --no-previews >/dev/null
t2=$(date +%s.%N)
anchor=$("$PY" -c "print(f'project one scan: container {$t1 - $t0:.1f} s, host {$t2 - $t1:.1f} s')")

# --- up: podman before 4.6 ignores depends_on's health conditions, so the order is kept here
wait_healthy() { # container, seconds: podman runs no health timers without systemd, so run the check
  local deadline=$(($(date +%s) + $2))
  until podman healthcheck run "$1" >/dev/null 2>&1; do
    [ "$(date +%s)" -lt "$deadline" ] || fail "$1 not healthy after $2 s"
    sleep 2
  done
}
stamp "starting postgres, redis, server, two workers"
mkdir -p "$DATA_VOLUME" && chown 10001:10001 "$DATA_VOLUME"
t0=$(date +%s)
"${compose[@]}" up -d postgres redis >/dev/null 2>&1
wait_healthy "$(ctr postgres)" 120
wait_healthy "$(ctr redis)" 60
"${compose[@]}" up -d --scale worker=2 server worker >/dev/null 2>&1
wait_healthy "$(ctr server)" 300
curl -fsS "http://127.0.0.1:$SERVER_PORT/api/v1/health" >/dev/null || fail "health through port $SERVER_PORT failed"
up_s=$(($(date +%s) - t0))
[ "$(podman exec "$(ctr server)" id -u)" = 10001 ] || fail "the server runs as root"

# --- the work: a user, scans, ingest, training with a worker killed, predictions
password=$("$PY" -c "import secrets; print(secrets.token_urlsafe(16))")
podman exec "$(ctr server)" spherelabel users add smoke --role admin --password "$password" >/dev/null
stamp "uploading, ingesting, training (one worker is killed on the way)"
t0=$(date +%s)
result=$("$PY" scripts/compose_smoke_api.py --server "http://127.0.0.1:$SERVER_PORT" \
  --user smoke --password "$password" --project "$VIEWER_PROJECT" --scans "$work/scans" \
  --workers "$(ctr worker)" "${project}_worker_2" --podman podman) || exit 1
work_s=$(($(date +%s) - t0))

# --- the viewer on the project: viewer-folders runs first, then the viewer. --no-deps: podman 4.3
# cannot start a container whose dependencies have dependencies of their own ("not found in input list")
stamp "starting the viewer"
"${compose[@]}" up -d --no-deps viewer-folders >/dev/null 2>&1
[ "$(timeout 300 podman wait "$(ctr viewer-folders)")" = 0 ] || fail "viewer-folders failed"
"${compose[@]}" up -d --no-deps viewer >/dev/null 2>&1
wait_healthy "$(ctr viewer)" 180
page=$(curl -fsS "http://127.0.0.1:$VIEWER_PORT/") || fail "viewer page through port $VIEWER_PORT failed"
grep -qi "<html" <<<"$page" || fail "the viewer page is no HTML page"

stamp "tearing down"
teardown
[ -z "$(podman ps -a -q --filter "label=com.docker.compose.project=$project")" ] || fail "containers left"
total_s=$(($(date +%s) - t_start))
echo "compose-smoke: ok: build ${build_s} s (image ${size_mb} MB), first up ${up_s} s, work ${work_s} s, total ${total_s} s; ${anchor}; $result"
