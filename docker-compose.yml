# Emulator + ground station, one image, host networking (MAVLink stays on 127.0.0.1 and uses PX4
# SITL's ports).   MISSION=missions/octahedron.toml docker compose up --abort-on-container-exit
# The GCS flies the mission, writes flight.tlog, ticks.csv and report.json into ./logs, prints the
# report and exits; --abort-on-container-exit then stops the emulator and returns the GCS's code.
# The GCS follows the emulator's clock (--clock vehicle), so a busy host cannot skew the mission.
version: "3.8"

x-image: &image ${FORMATION_IMAGE:-formation-gcs:local}

services:
  sim:
    build:
      context: .
      network: host
      args:
        BASE: ${BASE:-python:3.11-slim}
        PIP_ARGS: ${PIP_ARGS:-}
    image: *image
    network_mode: host
    volumes:
      - ./missions:/work/missions:ro
    command: >-
      formation-sim serve --mission ${MISSION:-missions/cube.toml} --bind 127.0.0.1
      --speed ${SPEED:-1}

  gcs:
    image: *image
    network_mode: host
    depends_on:
      - sim
    volumes:
      - ./missions:/work/missions:ro
      - ${LOGS:-./logs}:/logs
    command: >-
      formation-gcs fly ${MISSION:-missions/cube.toml} --clock vehicle
      --time-scale ${SPEED:-1} --command ${COMMAND:-acceleration} --log /logs --no-status
