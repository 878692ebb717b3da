# The fleet deployment: a zenohd router and the project's services as its clients, all
# from one image (Dockerfile). Validate offline with: docker-compose config
# The twin and API services join this file with their issues (4 and 6).
name: boiler-twin

services:
  zenohd:
    # version matched to the Python library (eclipse-zenoh 1.10.x)
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/zenoh/zenohd.json5"]
    volumes:
      - ./deploy/zenohd.json5:/etc/zenoh/zenohd.json5:ro
    ports:
      - "127.0.0.1:7447:7447"
    restart: unless-stopped

  sensors:
    build: .
    image: boiler-twin:latest
    command:
      - boiler-twin
      - sensors
      - --zenoh-config
      - /etc/boiler-twin/zenoh-client.json5
      - --boilers
      - "4"
    entrypoint: []
    depends_on:
      - zenohd
    restart: unless-stopped
    stop_signal: SIGTERM
