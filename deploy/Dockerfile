# The image the Slurm and Kubernetes files run: the tinynav CLI (release build, simulator and
# MCAP support), Mesa's lavapipe so the GPU backend runs on any node (a real GPU's Vulkan driver
# is used instead when the node exposes one), and the Python training package for `tinynav train`.
#   docker build -f deploy/Dockerfile -t tinynav:latest .
# TORCH_INDEX: an extra pip index for torch (PyTorch's CPU-only wheel index keeps the image
# small; empty = PyPI's default wheel). Not built in CI: no image registry is reachable there.
FROM rust:1-bookworm AS build
WORKDIR /src
COPY Cargo.toml Cargo.lock ./
COPY src src
COPY shaders shaders
COPY weights weights
COPY examples examples
COPY benches benches
COPY tests tests
RUN cargo build --release --locked --features mcap --bin tinynav

FROM debian:bookworm-slim
ARG TORCH_INDEX=""
RUN apt-get update \
 && apt-get install -y --no-install-recommends mesa-vulkan-drivers libvulkan1 python3 python3-venv \
    ca-certificates \
 && rm -rf /var/lib/apt/lists/*
COPY training /opt/tinynav/training
RUN python3 -m venv /opt/venv \
 && /opt/venv/bin/pip install --no-cache-dir ${TORCH_INDEX:+--extra-index-url "$TORCH_INDEX"} \
    /opt/tinynav/training
COPY --from=build /src/target/release/tinynav /usr/local/bin/tinynav
ENV PATH=/opt/venv/bin:$PATH \
    WGPU_BACKEND=vulkan
# `tinynav train` runs `python3 -m tinynav_training.train`: the venv's python3, package installed.
WORKDIR /opt/tinynav
ENTRYPOINT ["tinynav"]
