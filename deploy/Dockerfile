# Multi-stage build of the `neonav` binary. Build from the repository root:
#   docker build -f deploy/Dockerfile -t neonav:latest .
# GPU learner image (wgpu backend, Vulkan in the runtime image):
#   docker build -f deploy/Dockerfile --build-arg FEATURES=wgpu --build-arg RUNTIME_PACKAGES="libvulkan1 mesa-vulkan-drivers" -t neonav:gpu .

FROM rust:1.95-bookworm AS build
ARG FEATURES=""
WORKDIR /src
COPY . .
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target \
    cargo build --release -p neonav-cli ${FEATURES:+--features ${FEATURES}} \
    && cp target/release/neonav /usr/local/bin/neonav

FROM debian:bookworm-slim
ARG RUNTIME_PACKAGES=""
RUN apt-get update \
    && apt-get install -y --no-install-recommends ca-certificates ${RUNTIME_PACKAGES} \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --uid 10001 --create-home neonav
COPY --from=build /usr/local/bin/neonav /usr/local/bin/neonav
USER 10001
WORKDIR /home/neonav
ENTRYPOINT ["/usr/local/bin/neonav"]
CMD ["--help"]
