# coma-dist image: one image for the learner, the workers and `coma keys` (docker/docker-compose.yml,
# docker/docker-stack.yml, docker/k8s/). Build from the repository root:
#
#   docker build -f docker/Dockerfile -t coma-dist:0.1.0 .                      # CPU torch (default)
#   docker build -f docker/Dockerfile -t coma-dist:0.1.0-cuda \
#       --build-arg TORCH_INDEX=https://pypi.org/simple .                        # CUDA torch (for --device cuda)
#
# TORCH_INDEX is the package index torch is installed from: the default, PyTorch's CPU wheel index, gives a
# small CPU-only torch; PyPI's Linux torch wheel is the CUDA build (it brings the CUDA runtime as nvidia-*
# packages; the host needs only the NVIDIA driver and container toolkit). One of PyTorch's CUDA indexes
# (https://download.pytorch.org/whl/cuXXX, any variant published for this torch version) works as well.
#
# Layers, slowest-changing first: torch, then the other dependencies (read from pyproject.toml, without
# the package, at the exact versions of docker/constraints.txt), then the code, so a code change rebuilds only
# the last layers. BASE_IMAGE is a fixed patch release, so a rebuild gets the same Python; for a release, pin
# it by digest too (python:3.11.11-slim-bookworm@sha256:..., from `docker buildx imagetools inspect`), or
# give a locally made base (e.g. debootstrap + docker import, with a python3 that has pip) where no registry
# is reachable.
#
# PACKAGES_FROM says where pip finds packages: `index` (the default: torch from TORCH_INDEX, the rest from PyPI)
# or `wheelhouse`: only the wheels in docker/wheelhouse/ (pip download of the same pins), so that
# `docker build --network none` works where no index is reachable. scripts/check_deploy.sh builds so, on a
# debootstrapped base. The wheels stay in one layer of such an image (about 300 MB); an index build copies
# only the folder's README.
ARG BASE_IMAGE=python:3.11.11-slim-bookworm
# checkov:skip=CKV_DOCKER_7: the base is the BASE_IMAGE argument, a fixed patch release by default (never latest)
FROM ${BASE_IMAGE}

ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
ARG PACKAGES_FROM=index
ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    COMA_CONFIG_DIR=/opt/coma-dist/configs \
    NUMBA_CACHE_DIR=/var/cache/coma/numba \
    MPLCONFIGDIR=/tmp/matplotlib \
    COMA_HEALTH_PORT=9100

COPY docker/wheelhouse /tmp/wheelhouse
# A wheelhouse build points every pip call below at the wheels alone (pip reads /etc/pip.conf in a venv too).
RUN case "${PACKAGES_FROM}" in \
      index) ;; \
      wheelhouse) printf '[global]\nno-index = true\nfind-links = /tmp/wheelhouse\n' > /etc/pip.conf ;; \
      *) echo "PACKAGES_FROM must be index or wheelhouse, not '${PACKAGES_FROM}'" >&2; exit 2 ;; \
    esac
RUN pip install --index-url "${TORCH_INDEX}" "torch==2.13.0"

WORKDIR /opt/coma-dist
COPY pyproject.toml docker/constraints.txt /tmp/src/
# The dependency list (and the viz extra: replay GIFs) straight from pyproject.toml.
RUN python -c "import tomllib; p = tomllib.load(open('/tmp/src/pyproject.toml', 'rb'))['project']; \
print('\n'.join(p['dependencies'] + p['optional-dependencies']['viz']))" > /tmp/requirements.txt \
    && pip install -c /tmp/src/constraints.txt -r /tmp/requirements.txt \
    && rm /tmp/requirements.txt

# The runtime user (uid/gid 10001), made before anything is compiled so that what it must write is its own:
# /runs (run directories), /keys and /worker-keys (compose volumes made by `coma keys`: the learner's set and a
# worker's), /grafana-secret (the compose Grafana password, which Grafana's own user must read), the numba cache.
RUN groupadd --gid 10001 coma \
    && useradd --uid 10001 --gid 10001 --create-home --shell /usr/sbin/nologin coma \
    && mkdir -p /runs /keys /worker-keys /grafana-secret "${NUMBA_CACHE_DIR}" \
    && chown coma:coma /runs /keys /worker-keys /grafana-secret "${NUMBA_CACHE_DIR}" \
    && chmod 0700 /keys /worker-keys && chmod 0755 /grafana-secret

COPY README.md setup.py /tmp/src/
COPY coma_dist /tmp/src/coma_dist
COPY workers /tmp/src/workers
COPY learner /tmp/src/learner
COPY configs /tmp/src/configs
# Not editable: a plain install (setup.py copies configs/ into the package); the three commands land on PATH.
# The sources go away again, so nothing imports them instead of the installed package (numba keys its cache
# by the source file's path); /opt/coma-dist keeps configs/ for the command lines (configs/3m.yaml).
RUN pip install --no-deps /tmp/src \
    && cp -r /tmp/src/configs /opt/coma-dist/configs \
    && rm -rf /tmp/src /tmp/wheelhouse && { [ "${PACKAGES_FROM}" = index ] || rm /etc/pip.conf; } \
    && coma --help >/dev/null && coma-learner --help >/dev/null && coma-worker --help >/dev/null

USER coma
# Compile the simulator's numba kernels (cache=True) as the runtime user into NUMBA_CACHE_DIR, so a worker
# starts in well under a second. The cache is for the build machine's CPU; on another CPU model numba
# compiles once more into the same (writable) folder. Kubernetes pods copy it into an emptyDir first.
RUN python -c "from coma_dist.sim.engine import BatchedSim; BatchedSim('3m'); BatchedSim('MMM')"

# episodes (PULL), parameters (PUB), control (ROUTER), learner metrics; a worker serves its metrics on 9101.
EXPOSE 5555 5556 5557 9100 9101
# /healthz of the daemon in this container; a worker sets COMA_HEALTH_PORT=9101 (compose and stack do).
HEALTHCHECK --interval=30s --timeout=10s --start-period=120s --retries=3 \
    CMD coma health --port "${COMA_HEALTH_PORT}" --timeout 5
# The learner with CURVE on: mount a `coma keys` folder readable by uid 10001 at /keys
# (docker run -v coma-keys:/keys:ro ...). Compose, stack and Kubernetes give their own command.
CMD ["coma-learner", "configs/3m.yaml", "--bind", "0.0.0.0", "--keys-dir", "/keys", "--resume", "auto", \
     "--metrics-port", "9100", "--metrics-bind", "0.0.0.0", "--run-dir", "/runs/3m"]
