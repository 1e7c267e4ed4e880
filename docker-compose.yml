# physmotion: the studio, and (profile `cluster`) a Ray head with scalable Ray workers.
#
#   docker compose up --build                          # studio on :8000, rollouts in local processes
#   PHYSMOTION_EXECUTOR=ray RAY_ADDRESS=ray-head:6379 \
#     docker compose --profile cluster up --build --scale ray-worker=4
#                                                      # studio's rollouts on the Ray cluster
# Settings (environment of `docker compose`): PHYSMOTION_EXECUTOR (local | ray, default local),
# RAY_ADDRESS (empty: none), RAY_HEAD_CPUS (rollout actors on the head, default 1),
# RAY_WORKER_CPUS (per worker, default 1). See docs/user/service.md.
# Access (docs/user/service.md): PHYSMOTION_TOKEN (the studio's access token; empty: one is generated at
# start, `docker compose logs studio` shows it with the address to open), PHYSMOTION_PUBLISH (the
# host address the port is published on, default 127.0.0.1: this machine only), PHYSMOTION_HOSTS
# (names the studio is opened by besides localhost and IP addresses, comma-separated).

x-physmotion: &physmotion
  build:
    context: .
    dockerfile: deploy/Dockerfile
  image: physmotion:latest
  environment: &env
    RAY_USAGE_STATS_ENABLED: "0"
    OMP_NUM_THREADS: "1"
    PHYSMOTION_SHARED: /app/shared

services:
  studio:
    <<: *physmotion
    command: ["gunicorn", "-c", "deploy/gunicorn.conf.py", "physmotion.server.asgi:create_asgi({'EXECUTOR': '${PHYSMOTION_EXECUTOR:-local}'})"]
    environment:
      <<: *env
      PHYSMOTION_DATA: /data
      PHYSMOTION_BIND: 0.0.0.0:8000   # inside the container; a token is required on it
      PHYSMOTION_TOKEN: ${PHYSMOTION_TOKEN:-}
      PHYSMOTION_HOSTS: ${PHYSMOTION_HOSTS:-}
      RAY_ADDRESS: ${RAY_ADDRESS:-}
    ports:
      - "${PHYSMOTION_PUBLISH:-127.0.0.1}:8000:8000"
    volumes:
      - physmotion-data:/data
    depends_on:
      ray-head:
        condition: service_started
        required: false   # only with --profile cluster
    restart: unless-stopped

  ray-head:
    <<: *physmotion
    profiles: [cluster]
    command: ["sh", "-c", "ray start --head --node-ip-address=$$(hostname -i) --port=6379 --num-cpus=${RAY_HEAD_CPUS:-1} --include-dashboard=false --disable-usage-stats --block"]
    shm_size: 2gb
    expose:
      - "6379"

  ray-worker:
    <<: *physmotion
    profiles: [cluster]
    command: ["sh", "-c", "ray start --address=ray-head:6379 --node-ip-address=$$(hostname -i) --num-cpus=${RAY_WORKER_CPUS:-1} --disable-usage-stats --block"]
    shm_size: 2gb
    depends_on:
      - ray-head
    deploy:
      replicas: 2

volumes:
  physmotion-data:
