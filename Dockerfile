# companion service image: slim Python base, non-root user, the service as entrypoint.
#   docker build -t companion .
#   docker run --rm --network host companion run --connect udpin://0.0.0.0:14540 \
#       --broker mqtt://127.0.0.1:1883 --params /etc/companion/service.toml
# Configure by arguments, a params file mounted at /etc/companion, or COMPANION_* env vars
# (COMPANION_CONNECT, COMPANION_BROKER, COMPANION_VEHICLE_ID, COMPANION_PARAMS).
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
RUN groupadd --system companion && useradd --system --gid companion --home /var/lib/companion \
        --create-home --shell /usr/sbin/nologin companion
WORKDIR /opt/companion
COPY pyproject.toml README.md ./
COPY companion ./companion
RUN pip install --no-compile . && rm -rf /root/.cache
USER companion
WORKDIR /var/lib/companion
ENTRYPOINT ["companion"]
CMD ["run", "--help"]
