# SphereLabel scaled out: PostgreSQL + Redis, the API server, workers and the 3D viewer on one data volume.
# Settings come from .env (see .env.example). GPU workers: `docker compose --profile gpu up`.
# Compose variables: DATA_VOLUME (a named volume, or a path such as an NFS mount: see docs/deploy.md),
# SERVER_PORT, VIEWER_PORT, VIEWER_PROJECT, SPHERELABEL_IMAGE, POSTGRES_IMAGE, REDIS_IMAGE.
x-app: &app
  build: .
  image: ${SPHERELABEL_IMAGE:-spherelabel:latest}
  env_file:
    - path: .env
      required: false
  environment:
    SPHERELABEL_DATA_DIR: /data
    # `environment` wins over env_file: the URLs are compose variables so that a worker machine's
    # .env can point them at the first machine's services
    SPHERELABEL_DATABASE_URL: ${SPHERELABEL_DATABASE_URL:-postgresql+psycopg://spherelabel:spherelabel@postgres:5432/spherelabel}
    SPHERELABEL_QUEUE_URL: ${SPHERELABEL_QUEUE_URL:-redis://redis:6379/0}
  volumes:
    - ${DATA_VOLUME:-data}:/data
  depends_on:
    postgres:
      condition: service_healthy
    redis:
      condition: service_healthy

services:
  postgres:
    image: ${POSTGRES_IMAGE:-postgres:16}
    environment:
      POSTGRES_USER: spherelabel
      POSTGRES_PASSWORD: spherelabel
      POSTGRES_DB: spherelabel
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "spherelabel"]
      interval: 5s
      retries: 10

  redis:
    image: ${REDIS_IMAGE:-redis:7}
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - redisdata:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      retries: 10

  server:
    <<: *app
    command: ["spherelabel", "serve", "--host", "0.0.0.0", "--port", "8000"]
    ports:
      - "${SERVER_PORT:-8000}:8000"
    healthcheck:
      test: ["CMD", "python3", "-c", "import sys, urllib.request as u; sys.exit(u.urlopen('http://127.0.0.1:8000/api/v1/health', timeout=4).status != 200)"]
      interval: 10s
      timeout: 5s
      retries: 6

  worker:
    <<: *app
    command: ["spherelabel", "worker", "--concurrency", "2"]
    deploy:
      replicas: 1

  worker-gpu:
    <<: *app
    profiles: ["gpu"]
    command: ["spherelabel", "worker", "--concurrency", "1", "--device", "cuda:0"]
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]

  # One shot before the viewer: the project's stored scans (links to the ingest's artefacts),
  # current masks and the active model's predictions as the viewer's folders. A snapshot:
  # `docker compose run --rm viewer-folders` and restart the viewer to refresh it. On a fresh
  # install it waits (up to a week) for the project to be created, so the viewer starts then.
  viewer-folders:
    <<: *app
    command: ["spherelabel", "viewer-folders", "--project", "${VIEWER_PROJECT:-demo}", "--out", "/data/viewer", "--wait-s", "604800"]
    depends_on:
      server:
        condition: service_healthy
    restart: "no"

  viewer:
    <<: *app
    command: ["spherelabel", "viewer", "--data", "/data/viewer/data", "--masks", "/data/viewer/masks", "--predictions", "/data/viewer/predictions", "--host", "0.0.0.0", "--port", "8080"]
    depends_on:
      viewer-folders:
        condition: service_completed_successfully
    ports:
      - "${VIEWER_PORT:-8080}:8080"
    healthcheck:
      test: ["CMD", "python3", "-c", "import sys, urllib.request as u; sys.exit(u.urlopen('http://127.0.0.1:8080/', timeout=4).status != 200)"]
      interval: 10s
      timeout: 5s
      retries: 6

volumes:
  data:
  pgdata:
  redisdata:
