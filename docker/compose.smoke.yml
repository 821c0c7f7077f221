# scripts/compose-smoke.sh's changes to docker-compose.yml: workers of one slot each (a two-member
# ensemble then trains on both), heartbeats fast enough that a killed worker's member is taken over
# within seconds, review regions that exist on the smoke's coarse 1° grid.
services:
  worker:
    command: ["spherelabel", "worker", "--concurrency", "1", "--threads", "1"]
    environment:
      SPHERELABEL_WORKER_HEARTBEAT_S: "1"
      SPHERELABEL_WORKER_STALE_AFTER_S: "10"
      SPHERELABEL_WORKER_SWEEP_S: "2"
      SPHERELABEL_WORKER_REVIEW__MIN_AREA: "4"
