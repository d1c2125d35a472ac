# hycbf: a multi-stage build to a small runtime image that runs `hycbf serve`.
#
#   docker build -t hycbf .
#   docker run --rm -p 8080:8080 -v hycbf-data:/data hycbf
#
# The database lives on the /data volume (HYCBF_DB), or HYCBF_DB is a postgres:// URL shared with
# other processes (compose.yaml); every `hycbf serve` flag can be set with its environment
# variable (HYCBF_WORKERS, HYCBF_FILTER_CACHE_MB, HYCBF_MAX_BODY_BYTES, ...).

FROM rust:1.95-slim-bookworm AS build
WORKDIR /src
COPY . .
# SQLite is compiled in (sqlx's bundled libsqlite3), so no system libraries are needed.
RUN cargo build --release --locked --bin hycbf \
    && strip target/release/hycbf

FROM debian:bookworm-slim
RUN useradd --system --uid 10001 --home-dir /data --shell /usr/sbin/nologin hycbf \
    && mkdir -p /data \
    && chown hycbf:hycbf /data
COPY --from=build /src/target/release/hycbf /usr/local/bin/hycbf
COPY --from=build /src/api /usr/share/hycbf/api
USER hycbf
WORKDIR /data
VOLUME ["/data"]
ENV HYCBF_DB=/data/hycbf.db \
    HYCBF_ADDR=0.0.0.0:8080 \
    HYCBF_LOG=info,sqlx=warn,tower_http=warn
EXPOSE 8080
# SIGTERM stops claiming jobs and puts running ones back in the queue before exiting.
STOPSIGNAL SIGTERM
ENTRYPOINT ["hycbf"]
CMD ["serve"]
