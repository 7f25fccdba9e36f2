# coma-dist image: one image for the learner and the workers (docker/docker-compose.yml).
# Build from the repository root:  docker build -f docker/Dockerfile -t coma-dist .
# torch is pinned and installed first, in a layer of its own, so code changes do not reinstall it.
# Pass --build-arg PIP_EXTRA="--index-url <your CPU wheel index>" to get a small CPU-only torch.
FROM python:3.11-slim
ARG PIP_EXTRA=""
ENV PYTHONUNBUFFERED=1 \
    COMA_CONFIG_DIR=/opt/coma-dist/configs \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
RUN pip install ${PIP_EXTRA} "torch==2.13.0"

WORKDIR /opt/coma-dist
COPY pyproject.toml README.md ./
COPY coma_dist coma_dist
COPY workers workers
COPY learner learner
COPY configs configs
# Not editable: the image holds a plain install; the three commands must land on PATH.
# The simulator's numba kernels are compiled here, into the installed package's cache, so a worker
# starts in well under a second instead of compiling them for a few seconds (as root: the cache is read-only later).
RUN pip install ".[viz]" \
    && coma --help >/dev/null && coma-learner --help >/dev/null && coma-worker --help >/dev/null \
    && python -c "from coma_dist.sim.engine import BatchedSim; BatchedSim('3m'); BatchedSim('MMM')"

# Run unprivileged; /runs is where the learner writes run directories (a volume in compose).
RUN useradd --create-home --uid 10001 coma && mkdir /runs && chown coma:coma /runs
USER coma

# episodes (PULL), parameters (PUB), control (ROUTER), learner /metrics; workers serve /metrics on 9101.
EXPOSE 5555 5556 5557 9100 9101
CMD ["coma-learner", "configs/3m.yaml", "cluster.host=0.0.0.0", "--metrics-port", "9100", "--run-dir", "/runs/3m"]
