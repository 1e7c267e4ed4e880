# One image for the studio and the Ray nodes (the same Python, physmotion and Ray versions
# everywhere: Ray actors unpickle physmotion's classes on the workers).
#   docker compose build            (context: the repository root)
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 \
    RAY_USAGE_STATS_ENABLED=0 OMP_NUM_THREADS=1 \
    PHYSMOTION_SHARED=/app/shared PHYSMOTION_DATA=/data PHYSMOTION_BIND=0.0.0.0:8000

# pybullet builds from source on some platforms; libgl for mediapipe's cv2
RUN apt-get update && apt-get install -y --no-install-recommends build-essential libgl1 libglib2.0-0 \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /app
COPY backend/pyproject.toml backend/
COPY backend/physmotion backend/physmotion
COPY shared shared
COPY deploy deploy
RUN pip install "./backend[detect,server,cluster]"

VOLUME ["/data"]
EXPOSE 8000
# the access token: $PHYSMOTION_TOKEN, else generated at start and printed with the address to open
CMD ["gunicorn", "-c", "deploy/gunicorn.conf.py", "physmotion.server.asgi:create_asgi()"]
