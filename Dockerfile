# One image for every SphereLabel service (server, worker, viewer); the command picks the role.
FROM python:3.11-slim-bookworm
RUN apt-get update && apt-get install -y --no-install-recommends libusb-1.0-0 libgomp1 curl \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY pyproject.toml README.md ./
COPY spherelabel spherelabel
COPY contracts contracts
COPY models models
COPY server server
COPY workers workers
COPY experiments experiments
COPY app app
COPY frontend frontend
RUN pip install --no-cache-dir .
ENV SPHERELABEL_DATA_DIR=/data \
    SPHERELABEL_FRONTEND_DIR=/app/frontend
VOLUME /data
EXPOSE 8000 8080
CMD ["spherelabel", "serve", "--host", "0.0.0.0", "--port", "8000"]
