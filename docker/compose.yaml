# docker compose -f docker/compose.yaml up --build
# Scale out: docker compose -f docker/compose.yaml up --scale graspfield=3 (put a load
# balancer in front and drop the host port mapping; see docker/README.md).
services:
  graspfield:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: graspfield:latest
    ports:
      - "127.0.0.1:8000:8000"
    environment:
      GF_MODEL_DIR: /models
      # Set to /mano/MANO_RIGHT.pkl after putting the file in MANO_DIR (research licence;
      # never bundled). Empty: the open hand.
      GF_HAND_MODEL: ${GF_HAND_MODEL:-}
      GF_WORKERS: ${GF_WORKERS:-1}
      GF_TORCH_THREADS: ${GF_TORCH_THREADS:-2}   # GF_WORKERS × this ≤ cpus below
      GF_QUEUE: ${GF_QUEUE:-8}
      GF_TIMEOUT_S: ${GF_TIMEOUT_S:-120}
      GF_MAX_UPLOAD_MB: ${GF_MAX_UPLOAD_MB:-50}
      GF_LOG_LEVEL: info
    volumes:
      - checkpoints:/models
      - ${MANO_DIR:-./mano}:/mano:ro
    deploy:
      resources:
        limits:
          cpus: "2"
          memory: 4g
    restart: unless-stopped

volumes:
  checkpoints:
