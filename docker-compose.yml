# The fleet deployment of one vessel: a zenohd router (TLS, passwords, access control)
# and the services as its clients, all from one image (Dockerfile).
#
#   boiler-twin secure init deploy/secure/fleet --vessel aurora \
#       --listen tls/0.0.0.0:7447 --router tls/zenohd:7447 \
#       --host zenohd --host localhost --mount-dir /run/secrets/zenoh
#   chown -R 10001 deploy/secure/fleet     # as root: the image's user reads its secrets
#   printf '%s' "$(openssl rand -hex 24)" > deploy/secure/fleet/api-key.txt
#   docker compose up -d
#
# Validate offline with: docker-compose config (tests/test_deploy.py does, and runs the
# services' commands and environment as local processes). The API is published on
# 127.0.0.1:8000 of the host; put a TLS proxy in front of it to reach it from elsewhere.
name: boiler-twin

x-service: &service
  image: boiler-twin:latest
  build:
    context: .
    dockerfile: Dockerfile
  restart: unless-stopped
  stop_signal: SIGTERM
  stop_grace_period: 20s
  depends_on:
    zenohd:
      condition: service_started
  volumes:
    - ./deploy/fleet.toml:/etc/boiler-twin/fleet.toml:ro

services:
  zenohd:
    # version matched to the Python library (eclipse-zenoh 1.10.x)
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/run/secrets/zenoh/router.json5"]
    secrets:
      - source: router_config
        target: /run/secrets/zenoh/router.json5
      - source: router_cert
        target: /run/secrets/zenoh/router.pem
      - source: router_key
        target: /run/secrets/zenoh/router-key.pem
      - source: credentials
        target: /run/secrets/zenoh/credentials.txt
    restart: unless-stopped

  sensors:
    <<: *service
    command:
      - boiler-twin
      - sensors
      - --manifest
      - /etc/boiler-twin/fleet.toml
      - --vessel
      - aurora
      - --zenoh-config
      - /run/secrets/zenoh/clients/gateway-aurora.json5
    secrets:
      - source: ca
        target: /run/secrets/zenoh/ca.pem
      - source: gateway_aurora
        target: /run/secrets/zenoh/clients/gateway-aurora.json5

  twin:
    <<: *service
    command:
      - boiler-twin
      - twin
      - --manifest
      - /etc/boiler-twin/fleet.toml
      - --vessel
      - aurora
      - --zenoh-config
      - /run/secrets/zenoh/clients/twin-aurora.json5
      - --journal
      - /var/lib/boiler-twin/journal.sqlite
      - --rrd
      - /var/lib/boiler-twin/recordings/twin.rrd
    volumes:
      - ./deploy/fleet.toml:/etc/boiler-twin/fleet.toml:ro
      - twin-data:/var/lib/boiler-twin
    secrets:
      - source: ca
        target: /run/secrets/zenoh/ca.pem
      - source: twin_aurora
        target: /run/secrets/zenoh/clients/twin-aurora.json5
    healthcheck:
      # the twin's liveliness tokens are up: it serves its boilers
      test:
        - CMD
        - python
        - -m
        - services.bus.probe
        - --zenoh-config
        - /run/secrets/zenoh/clients/twin-aurora.json5
        - --liveliness
        - fleet/aurora/*/twin/alive
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 90s

  api:
    <<: *service
    command:
      - boiler-twin
      - api
      - --host
      - 0.0.0.0
      - --port
      - "8000"
      - --manifest
      - /etc/boiler-twin/fleet.toml
      - --zenoh-config
      - /run/secrets/zenoh/clients/api.json5
      - --journal
      - /var/lib/boiler-twin/journal.sqlite
    environment:
      BOILER_TWIN_API_KEY_FILE: /run/secrets/api-key
      BOILER_TWIN_API_KEY_OWNER: bridge
    ports:
      - "127.0.0.1:8000:8000"
    volumes:
      - ./deploy/fleet.toml:/etc/boiler-twin/fleet.toml:ro
      # read-write: a reader of a WAL journal needs its shared-memory file
      - twin-data:/var/lib/boiler-twin
    secrets:
      - source: ca
        target: /run/secrets/zenoh/ca.pem
      - source: api_zenoh
        target: /run/secrets/zenoh/clients/api.json5
      - source: api_key
        target: /run/secrets/api-key
    healthcheck:
      test:
        - CMD
        - python
        - -c
        - "import urllib.request as u; u.urlopen('http://127.0.0.1:8000/health', timeout=5)"
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 30s

volumes:
  twin-data: {}

secrets:
  router_config:
    file: ./deploy/secure/fleet/router.json5
  router_cert:
    file: ./deploy/secure/fleet/router.pem
  router_key:
    file: ./deploy/secure/fleet/router-key.pem
  credentials:
    file: ./deploy/secure/fleet/credentials.txt
  ca:
    file: ./deploy/secure/fleet/ca.pem
  gateway_aurora:
    file: ./deploy/secure/fleet/clients/gateway-aurora.json5
  twin_aurora:
    file: ./deploy/secure/fleet/clients/twin-aurora.json5
  api_zenoh:
    file: ./deploy/secure/fleet/clients/api.json5
  api_key:
    file: ./deploy/secure/fleet/api-key.txt
