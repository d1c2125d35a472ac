# hycbf on more than one process: one PostgreSQL, two workers that run syntheses and answer, and
# two answer-only replicas (`--workers 0`) for /filter, /filter/batch, /simulate, grids and plots.
# Every process shares the store and the job queue; any of them takes POSTs. docs/operations.md,
# "Many processes on PostgreSQL", says how to run, size and back this up.
#
#   POSTGRES_PASSWORD=change-me HYCBF_API_KEYS=rw:WRITE-KEY,ro:READ-KEY docker compose up -d --build
#
# Ports on the host: 8081 and 8082 the workers, 8091 and 8092 the replicas (put a load balancer
# in front of those for the vehicles); PostgreSQL is not published.

x-hycbf: &hycbf
  build: .
  image: hycbf:latest
  restart: unless-stopped
  depends_on:
    postgres:
      condition: service_healthy
  environment: &hycbf-env
    HYCBF_DB: postgres://hycbf:${POSTGRES_PASSWORD:-hycbf}@postgres:5432/hycbf
    HYCBF_ADDR: 0.0.0.0:8080
    HYCBF_LOG: info,sqlx=warn,tower_http=warn
    # Required: every process listens beyond loopback (docs/http.md, "Access control").
    HYCBF_API_KEYS: ${HYCBF_API_KEYS:?set HYCBF_API_KEYS to rw:WRITE-KEY,ro:READ-KEY}
    HYCBF_JOB_STALE_SECS: "5"
  stop_signal: SIGTERM
  stop_grace_period: 30s

services:
  postgres:
    image: postgres:15
    restart: unless-stopped
    environment:
      POSTGRES_USER: hycbf
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-hycbf}
      POSTGRES_DB: hycbf
    command: ["postgres", "-c", "max_connections=100", "-c", "shared_buffers=256MB"]
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U hycbf -d hycbf"]
      interval: 2s
      timeout: 5s
      retries: 30

  worker-1:
    <<: *hycbf
    command: ["serve", "--workers", "1"]
    ports: ["8081:8080"]

  worker-2:
    <<: *hycbf
    command: ["serve", "--workers", "1"]
    ports: ["8082:8080"]

  replica-1:
    <<: *hycbf
    command: ["serve", "--workers", "0"]
    environment:
      <<: *hycbf-env
      HYCBF_FILTER_CACHE_MB: "1024"
    ports: ["8091:8080"]

  replica-2:
    <<: *hycbf
    command: ["serve", "--workers", "0"]
    environment:
      <<: *hycbf-env
      HYCBF_FILTER_CACHE_MB: "1024"
    ports: ["8092:8080"]

volumes:
  pgdata:
