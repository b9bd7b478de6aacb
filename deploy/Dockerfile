# The NIRF image: every binary (nirf, nirf-ingest, nirf-worker, nirf-api, nirf-agent) on a
# slim Debian. Build from the repository root:
#   docker build -f deploy/Dockerfile -t nirf:latest .
# GPU training needs the cuda feature and a CUDA base; see deploy/README.md.
FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
ARG FEATURES=""
RUN cargo build --release --locked --workspace --bins ${FEATURES:+--features "$FEATURES"} \
    && mkdir -p /out \
    && cp target/release/nirf target/release/nirf-ingest target/release/nirf-worker \
          target/release/nirf-api target/release/nirf-agent /out/

FROM debian:bookworm-slim
RUN apt-get update \
    && apt-get install -y --no-install-recommends ca-certificates \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --system --uid 10001 --home-dir /var/lib/nirf --create-home nirf
COPY --from=build /out/ /usr/local/bin/
USER 10001
WORKDIR /var/lib/nirf
# gRPC ingest, ingest metrics, query API.
EXPOSE 50051 9464 8080
ENTRYPOINT ["nirf"]
CMD ["--help"]
