# One image for every Boiler Twin service; the command picks the service:
#   docker run boiler-twin sensors --zenoh-config /run/secrets/zenoh/clients/gateway-aurora.json5
# It runs as the user twin (uid 10001), in /var/lib/boiler-twin: the journal, recordings
# and records go there (a named volume in docker-compose.yml), owned by that user.
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /app
COPY pyproject.toml README.md ./
COPY twin_core ./twin_core
COPY services ./services
COPY api ./api
COPY dashboards ./dashboards
COPY boiler_twin ./boiler_twin
RUN pip install . \
    && useradd --uid 10001 --create-home twin \
    && mkdir -p /var/lib/boiler-twin /etc/boiler-twin \
    && chown twin:twin /var/lib/boiler-twin
COPY deploy/zenoh-client.json5 /etc/boiler-twin/zenoh-client.json5
COPY deploy/fleet.toml /etc/boiler-twin/fleet.toml
USER twin
WORKDIR /var/lib/boiler-twin
ENTRYPOINT ["boiler-twin"]
CMD ["--help"]
