# One image for every SphereLabel service (server, worker, viewer); the command picks the role.
#   docker build -t spherelabel .                                     CPU torch from the PyTorch index
#   docker build --build-arg TORCH_INDEX_URL=https://download.pytorch.org/whl/cu128 -t spherelabel:gpu .
#   podman build --build-arg BASE_IMAGE=localhost/debian-base:bookworm …   no registry (see docs/deploy.md)
# BASE_IMAGE: any Debian bookworm image whose python3 (3.11+) has venv.
ARG BASE_IMAGE=python:3.11-slim-bookworm

FROM ${BASE_IMAGE} AS build
# Where torch and torchvision come from: the CPU builds by default (a CUDA build is ~5 GB more);
# empty = PyPI and docker/local/ only. TORCH_SPEC pins them when several builds are on offer.
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
ARG TORCH_SPEC="torch torchvision"
# docker/local/ is empty in the repository. A machine without the public indexes puts wheels there
# (pip's --find-links) and, behind a TLS-intercepting proxy, its CA bundle as ca.crt.
COPY docker/local/ /tmp/local/
RUN python3 -m venv /opt/spherelabel \
    && cp "$([ -f /tmp/local/ca.crt ] && echo /tmp/local/ca.crt || echo /etc/ssl/certs/ca-certificates.crt)" /tmp/pip-ca.crt
ENV PATH=/opt/spherelabel/bin:$PATH PIP_CERT=/tmp/pip-ca.crt \
    PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_FIND_LINKS=/tmp/local
RUN pip install ${TORCH_INDEX_URL:+--extra-index-url "$TORCH_INDEX_URL"} $TORCH_SPEC
# The dependencies (from pyproject.toml); the packages themselves are installed in the second stage.
COPY pyproject.toml /tmp/src/
RUN python3 -c "import tomllib; print('\n'.join(tomllib.load(open('/tmp/src/pyproject.toml', 'rb'))['project']['dependencies']))" > /tmp/requirements.txt \
    && pip install -r /tmp/requirements.txt

FROM ${BASE_IMAGE}
# A fixed uid so that a shared data folder (NFS, bind mount) can be given to it on every machine.
RUN groupadd --system --gid 10001 spherelabel \
    && useradd --system --uid 10001 --gid 10001 --home-dir /home/spherelabel --create-home spherelabel \
    && mkdir -p /data && chown spherelabel:spherelabel /data
COPY --from=build --chown=spherelabel:spherelabel /opt/spherelabel /opt/spherelabel
COPY frontend/index.html /app/frontend/index.html
COPY frontend/css /app/frontend/css
COPY frontend/js /app/frontend/js
ENV PATH=/opt/spherelabel/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    SPHERELABEL_DATA_DIR=/data \
    SPHERELABEL_FRONTEND_DIR=/app/frontend
USER spherelabel
WORKDIR /home/spherelabel
# The packages last, in this stage: an edit of the sources rebuilds from here, not the environment.
COPY --chown=spherelabel:spherelabel pyproject.toml README.md /tmp/src/
COPY --chown=spherelabel:spherelabel spherelabel /tmp/src/spherelabel
COPY --chown=spherelabel:spherelabel models /tmp/src/models
COPY --chown=spherelabel:spherelabel server /tmp/src/server
COPY --chown=spherelabel:spherelabel workers /tmp/src/workers
COPY --chown=spherelabel:spherelabel contracts /tmp/src/contracts
COPY --chown=spherelabel:spherelabel client /tmp/src/client
COPY --chown=spherelabel:spherelabel experiments /tmp/src/experiments
COPY --chown=spherelabel:spherelabel app /tmp/src/app
RUN pip install --no-deps --no-build-isolation --no-cache-dir --disable-pip-version-check /tmp/src \
    && rm -rf /tmp/src
# numba compiles every kernel on first use (about a minute): do it here, as the user that runs the
# services, so that the cache lies in the install (in-tree, where the package's source check sees it)
# and every container starts warm. A machine with another CPU compiles once into its container.
RUN spherelabel synth --out /tmp/warm --step 2 --seed 1 --format ply >/dev/null \
    && spherelabel project /tmp/warm/*.ply --out /tmp/warm/projected >/dev/null \
    && python -c "from spherelabel.vote import warm_up; warm_up()" \
    && rm -rf /tmp/warm
VOLUME /data
EXPOSE 8000 8080
CMD ["spherelabel", "serve", "--host", "0.0.0.0", "--port", "8000"]
