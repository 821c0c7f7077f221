# Redis from Debian's packages, for machines that reach no image registry (scripts/compose-smoke.sh).
# Like the official image: runs as redis, the append-only file in /data, and `redis-server ARGS`
# starts with protected mode off (it refuses every client from another container otherwise).
ARG BASE_IMAGE=debian:bookworm-slim
FROM ${BASE_IMAGE}
RUN apt-get update && apt-get install -y --no-install-recommends redis-server \
    && rm -rf /var/lib/apt/lists/* \
    && mkdir -p /data && chown redis:redis /data \
    && printf '#!/bin/sh\n[ "$1" = redis-server ] && shift && set -- redis-server --protected-mode no "$@"\nexec "$@"\n' \
       >/usr/local/bin/redis-entrypoint && chmod +x /usr/local/bin/redis-entrypoint
USER redis
WORKDIR /data
EXPOSE 6379
ENTRYPOINT ["redis-entrypoint"]
CMD ["redis-server"]
