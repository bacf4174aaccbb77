# Image with `ttpi` and `ttpi-worker` (build from the repository root:
#   docker build -f deploy/Dockerfile -t ttpi .)
FROM rust:1-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked -p coordinator -p worker --bins

FROM debian:bookworm-slim
COPY --from=build /src/target/release/ttpi /src/target/release/ttpi-worker /usr/local/bin/
COPY deploy/zenoh /etc/ttpi/zenoh
WORKDIR /data
ENTRYPOINT []
