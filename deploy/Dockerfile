# HF-GAT: one image for every role of a deployed swarm. The command is the role:
#   hfgat router | world | uav | region | ledger-peer | enroll | run | scenarios | ...
# (ENTRYPOINT is tini then `hfgat`; CMD defaults to `run`, the whole swarm in one container).
#
# Build from the repository root (see deploy/README.md):
#   docker build -f deploy/Dockerfile -t hfgat .                      # public python:3.11-slim base
#   podman build --ignorefile deploy/Dockerfile.dockerignore \
#     --build-arg BASE_IMAGE=localhost/debian-bookworm-python:local \
#     -f deploy/Dockerfile -t hfgat:local .                            # base from deploy/build-base.sh
#   docker buildx build --platform linux/amd64,linux/arm64 -f deploy/Dockerfile -t hfgat .
#
# Build arguments:
#   BASE_IMAGE       any Debian bookworm image with python3 (>= 3.11) and its venv module
#   TORCH_INDEX_URL  where torch comes from. The default is PyTorch's CPU index: PyPI's own
#                    Linux x86-64 torch 2.13.0 is the CUDA 13 build (~500 MB wheel plus
#                    several GB of nvidia/cuda-toolkit wheels). Where that index cannot be
#                    reached, put a CPU wheel in deploy/wheels/ and pass
#                    TORCH_INDEX_URL=https://pypi.org/simple: pip then takes the local
#                    2.13.0+cpu wheel and its pure-Python dependencies from PyPI.
#   ALLOW_CUDA_TORCH 1 to accept a CUDA build of torch; by default the build fails on one.
# Build secret (optional): `--secret id=ca-bundle,src=/etc/ssl/certs/ca-certificates.crt`
#   gives pip the build host's CA bundle, for a network whose proxy re-signs TLS; it is
#   mounted only while pip runs and is not stored in the image.
ARG BASE_IMAGE=python:3.11-slim-bookworm
# One stage: each step below is a layer keyed on its own text and inputs, so a rebuild
# after a change of the sources reruns only the last two steps. (A build stage with
# `COPY --from` of the venv would keep compilers out too, but podman re-hashes the 1.5 GB
# venv for that copy at every build: ~35 s even when nothing changed.)
FROM ${BASE_IMAGE}
ARG TORCH_VERSION=2.13.0
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
ARG ALLOW_CUDA_TORCH=0
LABEL org.opencontainers.image.title="hfgat" \
      org.opencontainers.image.description="HF-GAT UAV swarm over Eclipse Zenoh: one image, the command is the role" \
      org.opencontainers.image.licenses="Apache-2.0"
# a virtual environment in /opt/venv: Debian's python3 refuses system-wide pip installs
# (PEP 668); the same venv works on the python:3.11-slim base
ENV VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:$PATH \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_ROOT_USER_ACTION=ignore \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    OMP_NUM_THREADS=1 \
    OPENBLAS_NUM_THREADS=1 \
    MPLBACKEND=Agg \
    MPLCONFIGDIR=/tmp/matplotlib \
    NUMBA_CACHE_DIR=/tmp/numba

# tini where the base lacks it (python:3.11-slim; deploy/build-base.sh's base has it), the
# venv, and the unprivileged user. /id: one enrolled process's identity, mounted
# read-only; /data: results.
# DL3008 (pin apt versions): tini comes from the base's own Debian release; a pin would
# break the build at each Debian point release.
# hadolint ignore=DL3008
RUN if ! command -v tini >/dev/null; then \
        apt-get update \
        && apt-get install -y --no-install-recommends tini \
        && rm -rf /var/lib/apt/lists/*; \
    fi \
    && python3 -m venv /opt/venv \
    && groupadd --gid 10001 hfgat \
    && useradd --uid 10001 --gid 10001 --home-dir /data --no-create-home --shell /usr/sbin/nologin hfgat \
    && mkdir -p /data /id \
    && chown hfgat:hfgat /data

# Downloads go through a wheelhouse kept across builds (a cache mount, not in the image):
# pip's own HTTP cache stores nothing where a proxy strips the caching headers, and
# `pip wheel` also keeps the wheels it builds from source. Each step fills the wheelhouse,
# then installs from it alone.

# torch first and pinned: a looser requirement (the project asks torch>=2.4) would let pip
# pick PyPI's CUDA build. deploy/wheels/ may hold a local CPU wheel (see its README).
RUN --mount=type=cache,id=hfgat-wheelhouse,target=/wheelhouse \
    --mount=type=bind,source=deploy/wheels,target=/wheels \
    --mount=type=secret,id=ca-bundle,target=/run/secrets/ca-bundle \
    if [ -s /run/secrets/ca-bundle ]; then export PIP_CERT=/run/secrets/ca-bundle; fi; \
    pip wheel --wheel-dir /wheelhouse --find-links /wheels --find-links /wheelhouse \
        --index-url "${TORCH_INDEX_URL}" "torch==${TORCH_VERSION}" \
    && pip install --no-index --find-links /wheelhouse "torch==${TORCH_VERSION}" \
    && python -c 'import sys, torch; print("torch", torch.__version__, "cuda", torch.version.cuda); sys.exit(torch.version.cuda is not None and sys.argv[1] != "1")' "${ALLOW_CUDA_TORCH}"

# the project's other dependencies, from pyproject.toml alone (rebuilt when it changes).
# pyrvo has x86-64 wheels only: elsewhere (arm64) it builds from source with scikit-build-
# core, cmake and pybind11, so a C++ compiler (and Python's headers where the base lacks
# them) is installed for this step and removed in it.
# DL3008: as above. SC2086: $cc is a list of package names, split on purpose.
COPY pyproject.toml /src/
# hadolint ignore=DL3008,SC2086
RUN --mount=type=cache,id=hfgat-wheelhouse,target=/wheelhouse \
    --mount=type=secret,id=ca-bundle,target=/run/secrets/ca-bundle \
    if [ -s /run/secrets/ca-bundle ]; then export PIP_CERT=/run/secrets/ca-bundle; fi; \
    cc=""; \
    if [ "$(uname -m)" != x86_64 ]; then \
        cc="g++"; \
        python3 -c 'import os, sys, sysconfig; sys.exit(not os.path.exists(sysconfig.get_paths()["include"] + "/Python.h"))' \
            || cc="$cc python3-dev"; \
        apt-get update && apt-get install -y --no-install-recommends $cc; \
    fi; \
    python -c 'import re, sys, tomllib; deps = tomllib.load(open(sys.argv[1], "rb"))["project"]["dependencies"]; print("\n".join(d for d in deps if re.split(r"[\s<>=!~;\[]", d)[0].lower() != "torch"))' /src/pyproject.toml >/tmp/requirements.txt \
    && pip wheel --wheel-dir /wheelhouse --find-links /wheelhouse -r /tmp/requirements.txt \
    && pip install --no-index --find-links /wheelhouse -r /tmp/requirements.txt \
    && rm /tmp/requirements.txt \
    && if [ -n "$cc" ]; then \
        apt-get purge -y --auto-remove $cc && rm -rf /var/lib/apt/lists/*; \
    fi

# the clients' start: wait for the router's listener, then exec the role (deploy/wait-for.py)
COPY --chmod=0755 deploy/wait-for.py /usr/local/bin/hfgat-wait-for

# the project last (pyproject.toml's packages: hfgat fedmath compliance agents sim_world
# regional_server ledger), built with the venv's setuptools (>= 77, torch requires it)
WORKDIR /src
COPY README.md ./
COPY hfgat ./hfgat
COPY fedmath ./fedmath
COPY compliance ./compliance
COPY agents ./agents
COPY sim_world ./sim_world
COPY regional_server ./regional_server
COPY ledger ./ledger
RUN pip install --no-deps --no-build-isolation --no-index . \
    && pip check \
    && hfgat scenarios >/dev/null \
    && rm -rf /src

USER 10001:10001
WORKDIR /data
# the Zenoh router's TLS listener (hfgat router --listen tls/0.0.0.0:7447)
EXPOSE 7447
# tini as PID 1 forwards SIGTERM/SIGINT to hfgat and reaps its children; the launcher
# (`run`) shuts down cleanly on SIGINT (compose: stop_signal: SIGINT)
ENTRYPOINT ["/usr/bin/tini", "--", "hfgat"]
CMD ["run"]
