#!/usr/bin/env bash
# A Debian bookworm base image built from Debian packages, for machines that reach no image registry.
# It stands in for python:3.11-slim-bookworm: Debian's python3 (3.11) with venv, nothing else.
#   scripts/build-base-image.sh [IMAGE]        (default localhost/debian-base:bookworm)
# Needs root, mmdebstrap and podman. Skips the build when the image exists (FORCE=1 rebuilds).
set -euo pipefail
image=${1:-localhost/debian-base:bookworm}
mirror=${DEBIAN_MIRROR:-http://deb.debian.org/debian}
podman=(podman ${PODMAN_ARGS:-})

if [ "${FORCE:-0}" != 1 ] && "${podman[@]}" image exists "$image"; then
  echo "build-base-image: $image exists (FORCE=1 rebuilds)"
  exit 0
fi
for tool in mmdebstrap podman; do
  command -v "$tool" >/dev/null || { echo "build-base-image: $tool not found (apt-get install $tool)" >&2; exit 2; }
done
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
# minbase: dpkg, apt and the essential set; ca-certificates so pip and apt over https work in builds.
mmdebstrap --variant=minbase --include=python3,python3-venv,ca-certificates \
  --aptopt='Acquire::Languages "none"' --dpkgopt='path-exclude=/usr/share/doc/*' \
  --dpkgopt='path-exclude=/usr/share/man/*' --dpkgopt='path-exclude=/usr/share/locale/*' \
  bookworm "$work/rootfs.tar" "$mirror"
"${podman[@]}" import --change 'CMD ["/bin/bash"]' --change 'ENV LANG=C.UTF-8' \
  "$work/rootfs.tar" "$image" >/dev/null
echo "build-base-image: $image ($("${podman[@]}" image inspect --format '{{.Size}}' "$image") bytes)"
