# coma-dist image: the pinned torch first, then the project with its viz extra.
# Pass --build-arg PIP_EXTRA="--index-url <your CPU wheel index>" to get a small CPU-only torch.
FROM python:3.11-slim
ARG PIP_EXTRA=""
WORKDIR /opt/coma-dist
COPY pyproject.toml README.md ./
COPY coma_dist coma_dist
COPY workers workers
COPY learner learner
COPY configs configs
RUN pip install --no-cache-dir ${PIP_EXTRA} "torch==2.13.0" && pip install --no-cache-dir ".[viz]"
ENTRYPOINT ["coma"]
CMD ["train", "configs/3m.yaml", "--inline"]
