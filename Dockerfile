# evac serve in a container: the same steps as `make venv` (system libraries, then the pinned packages),
# with Ray so that the image also runs localization replicas on a Ray cluster (docs/deployment.md).
#   docker build -t evac .
#   docker run --rm -p 8000:8000 -v $PWD/maps:/maps:ro evac \
#       evac serve --floorplan /maps/building/map.yaml --map /maps/building --host 0.0.0.0 --port 8000
FROM python:3.11-slim

# system libraries the wheels link (scripts/system-deps.sh; no browser: the image runs no screenshot test)
COPY scripts/system-deps.sh /opt/evac/scripts/system-deps.sh
RUN EVAC_BROWSER=0 bash /opt/evac/scripts/system-deps.sh && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/evac
COPY pyproject.toml constraints.txt README.md ./
COPY evac ./evac
RUN python -m venv /opt/evac/.venv \
    && /opt/evac/.venv/bin/pip install --quiet --no-cache-dir --upgrade pip \
    && /opt/evac/.venv/bin/pip install --quiet --no-cache-dir -c constraints.txt '.[ray]'

ENV PATH=/opt/evac/.venv/bin:$PATH \
    OMP_NUM_THREADS=1 \
    EVAC_CACHE=/var/cache/evac
RUN useradd --create-home --uid 1000 evac && mkdir -p /var/cache/evac && chown evac /var/cache/evac
USER evac

EXPOSE 8000
# liveness: /healthz answers once the workers have loaded the map (the tick loop runs)
HEALTHCHECK --interval=15s --timeout=5s --start-period=120s --retries=3 \
    CMD python -c "import sys, httpx; sys.exit(httpx.get('http://127.0.0.1:8000/healthz', timeout=4).status_code != 200)"
CMD ["evac", "serve", "--floorplan", "evac/data/floorplans/small/map.yaml", "--host", "0.0.0.0", "--port", "8000"]
