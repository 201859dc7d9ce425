# graspfield REST service, CPU only.
#   docker build -f docker/Dockerfile -t graspfield .      (context: the repository root)
#   docker compose -f docker/compose.yaml up
# The install is `make venv`, the same target `make run` and `make test` use, so the image
# and CI install the same way; only the wheel index differs (CPU torch, see below).
FROM python:3.11-slim

# make runs the install; libgl/glib/gomp are runtime libraries of pymeshlab, pybullet, torch.
RUN apt-get update \
    && apt-get install -y --no-install-recommends make libgl1 libglib2.0-0 libgomp1 \
    && rm -rf /var/lib/apt/lists/*

# CPU wheels: torch==2.13.0 resolves to 2.13.0+cpu from this index (no CUDA libraries).
ENV PIP_EXTRA_INDEX_URL=https://download.pytorch.org/whl/cpu \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1

WORKDIR /app
COPY . /app
RUN make venv VENV=/opt/venv

# Bundled checkpoints seed the (named) checkpoint volume the first time it is mounted.
RUN mkdir -p /models \
    && find /app/model/checkpoints -maxdepth 1 -name '*.safetensors' -exec cp {} /models/ \; \
    && useradd --uid 10001 --create-home --shell /usr/sbin/nologin graspfield \
    && chown -R graspfield /models

ENV PATH=/opt/venv/bin:$PATH \
    GF_MODEL_DIR=/models
USER graspfield
EXPOSE 8000

# Ready = every checkpoint loaded and the workers up (503 otherwise); allow time to load.
HEALTHCHECK --interval=15s --timeout=5s --start-period=120s --retries=3 \
    CMD ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=4)"]

# One process per container; GF_WORKERS × GF_TORCH_THREADS ≤ the container's CPU limit.
CMD ["graspfield", "serve", "--host", "0.0.0.0", "--port", "8000"]
