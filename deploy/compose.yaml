# A whole swarm run in one container (the launcher forks every UAV process inside it),
# plus a standalone Zenoh router for tools that attach to the run from outside.
# Zenoh shared memory is disabled by the project's session configs; shm_size is raised
# anyway because Docker's default 64 MB /dev/shm is too small if it is ever enabled.
services:
  swarm:
    build:
      context: ..
      dockerfile: deploy/Dockerfile
    image: hfgat:latest
    command: ["run", "--scenario", "urban", "--uavs", "50", "--clock", "lockstep", "--out", "/data/run"]
    volumes:
      - ./data:/data
    shm_size: "256m"
    init: true
    stop_signal: SIGINT
    stop_grace_period: 30s
  router:
    image: hfgat:latest
    entrypoint: ["python", "-m", "hfgat.router"]
    command: ["--listen", "tcp/0.0.0.0:7447", "--run", "edge"]
    ports:
      - "7447:7447"
    init: true
