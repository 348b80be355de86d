# HF-GAT swarm image: x86-64 and arm64 (NVIDIA Jetson with JetPack 5/6: glibc >= 2.28,
# which zenoh's arm64 wheel needs). Build for both with:
#   docker buildx build --platform linux/amd64,linux/arm64 -f deploy/Dockerfile -t hfgat .
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    OMP_NUM_THREADS=1 \
    OPENBLAS_NUM_THREADS=1

WORKDIR /opt/hfgat
# the CPU build of torch first: a looser requirement would pull a CUDA build of several GB
RUN pip install --index-url https://download.pytorch.org/whl/cpu torch==2.13.0
COPY pyproject.toml README.md ./
COPY hfgat ./hfgat
COPY agents ./agents
COPY sim_world ./sim_world
COPY regional_server ./regional_server
COPY ledger ./ledger
RUN pip install . && useradd --system --uid 10001 --no-create-home hfgat
USER 10001
WORKDIR /data
ENTRYPOINT ["hfgat"]
CMD ["run", "--out", "/data/run"]
