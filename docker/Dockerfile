# coma-dist image: CPU torch first (small), then the project with its viz extra.
FROM python:3.11-slim
WORKDIR /opt/coma-dist
COPY pyproject.toml README.md ./
COPY coma_dist coma_dist
COPY workers workers
COPY learner learner
COPY configs configs
RUN pip install --no-cache-dir "torch==2.13.0" --index-url https://download.pytorch.org/whl/cpu \
 && pip install --no-cache-dir ".[viz]"
ENTRYPOINT ["coma"]
CMD ["train", "configs/3m.yaml", "--inline"]
