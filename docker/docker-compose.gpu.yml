# GPU learner for docker/docker-compose.yml: the learner runs on one NVIDIA GPU, the workers stay on CPU.
# Needs the NVIDIA driver and the NVIDIA Container Toolkit on the host. From the repository root:
#
#   docker-compose -f docker/docker-compose.yml -f docker/docker-compose.gpu.yml up --build --scale worker=8
#
# The learner's image is built with CUDA torch (TORCH_INDEX, see docker/Dockerfile) under a tag of its own,
# so the CPU image of the workers and of `keys` is not replaced.
services:
  learner:
    image: coma-dist:0.1.0-cuda
    build:
      context: ..
      dockerfile: docker/Dockerfile
      args:
        TORCH_INDEX: https://pypi.org/simple
    command: >-
      coma-learner configs/3m.yaml --bind 0.0.0.0 --keys-dir /keys --resume auto --threads 2 --device cuda
      --metrics-port 9100 --metrics-bind 0.0.0.0 --run-dir /runs/3m
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]
