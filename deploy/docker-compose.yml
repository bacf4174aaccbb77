# A ttpi cluster: one zenoh router, one coordinator running a sweep, N workers.
#   docker compose -f deploy/docker-compose.yml up --build --scale worker=4
# The policies and summary land in the `results` volume (/data/sweep).
services:
  router:
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/ttpi/zenoh/router.json5"]
    volumes:
      - ./zenoh/router.json5:/etc/ttpi/zenoh/router.json5:ro
    ports:
      - "7447:7447"

  worker:
    build:
      context: ..
      dockerfile: deploy/Dockerfile
    image: ttpi
    command: ["ttpi-worker", "--config", "/etc/ttpi/zenoh/worker.json5", "--threads", "0"]
    volumes:
      - ./zenoh/worker.json5:/etc/ttpi/zenoh/worker.json5:ro
    environment:
      RUST_LOG: "info,zenoh=warn"
    depends_on: [router]
    deploy:
      replicas: 2
    restart: unless-stopped

  coordinator:
    image: ttpi
    depends_on: [router, worker]
    command:
      - ttpi
      - sweep
      - hard-move
      - --grid
      - actuators=4,8,12
      - --workers
      - zenoh
      - --zenoh-config
      - /etc/ttpi/zenoh/coordinator.json5
      - --min-workers
      - "2"
      - --out-dir
      - /data/sweep
    volumes:
      - ./zenoh/coordinator.json5:/etc/ttpi/zenoh/coordinator.json5:ro
      - results:/data
    environment:
      RUST_LOG: "info,zenoh=warn"

volumes:
  results:
