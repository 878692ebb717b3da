# One image for every Boiler Twin service; the command picks the service:
#   docker run boiler-twin sensors --zenoh-config /etc/boiler-twin/zenoh-client.json5
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /app
COPY pyproject.toml README.md ./
COPY twin_core ./twin_core
COPY services ./services
COPY api ./api
COPY dashboards ./dashboards
COPY boiler_twin ./boiler_twin
RUN pip install . && useradd --create-home twin
COPY deploy/zenoh-client.json5 /etc/boiler-twin/zenoh-client.json5
USER twin
ENTRYPOINT ["boiler-twin"]
CMD ["--help"]
