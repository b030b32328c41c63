# The split on one Docker host: the router and the five services, every one a mutual-TLS client of
# the router with its role's certificate, as in deploy/README.md ("Deploy split onboard/offboard").
# On a real robot run only `router`, `perception`, `llm-reasoner`, `transfer`, `grasp-planner` on
# the offboard host and `robot-bridge` on the robot (AFT_CONNECT=tls/<offboard-host>:7447).
#   aft-handover certs --out deploy/certs && sudo chown -R 10001:10001 deploy/certs
#   mkdir -p deploy/secrets && touch deploy/secrets/llm_api_key     # the provider key, or empty
#   docker compose up -d --build && docker compose ps
# Checked without an engine: docker-compose -f docker-compose.yml config

x-service: &service
  restart: unless-stopped
  depends_on:
    router:
      condition: service_healthy
  volumes:
    - ./deploy/certs:/etc/aft-handover/certs:ro
  stop_grace_period: 20s

x-onboard-image: &onboard-image
  image: aft-handover:onboard
  build:
    context: .
    dockerfile: deploy/Dockerfile
    target: onboard

x-offboard-image: &offboard-image
  image: aft-handover:offboard
  build:
    context: .
    dockerfile: deploy/Dockerfile
    target: offboard
    args:
      TORCH_INDEX: ${TORCH_INDEX:-https://download.pytorch.org/whl/cpu}

x-health: &health
  interval: 15s
  timeout: 10s
  retries: 3
  start_period: 60s

services:
  router:
    <<: *onboard-image
    command: ["aft-handover", "router", "--config", "/app/deploy/router-tls.json5", "--listen", "tls/0.0.0.0:7447"]
    restart: unless-stopped
    ports:
      - "7447:7447"
    volumes:
      - ./deploy/certs:/etc/aft-handover/certs:ro
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 7447), 2).close()"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 10s

  robot-bridge:
    <<: [*service, *onboard-image]
    command: ["python", "-m", "services.robot_bridge"]
    environment:
      AFT_ROBOT: ${AFT_ROBOT:-r1}
      AFT_ZENOH_CONFIG: /app/deploy/onboard-tls.json5
      AFT_CONNECT: tls/router:7447
      AFT_BRIDGE_DRIVER: ${AFT_BRIDGE_DRIVER:-sim}
      # motion only when signed by the planner's key; events signed with the bridge's own
      AFT_BRIDGE_PLANNER_KEY: /etc/aft-handover/certs/planner-ed25519.pub
      AFT_BRIDGE_SIGNING_KEY: /etc/aft-handover/certs/bridge-ed25519.key
    healthcheck:
      <<: *health
      test: ["CMD", "aft-handover", "health", "robot-bridge"]
      start_period: 20s

  perception:
    <<: [*service, *offboard-image]
    command: ["python", "-m", "services.perception"]
    environment:
      AFT_ROBOT: ${AFT_ROBOT:-r1}
      AFT_ZENOH_CONFIG: /app/deploy/offboard-tls.json5
      AFT_CONNECT: tls/router:7447
    healthcheck:
      <<: *health
      test: ["CMD", "aft-handover", "health", "perception"]

  llm-reasoner:
    <<: [*service, *offboard-image]
    command: ["python", "-m", "services.llm_reasoner"]
    environment:
      AFT_ROBOT: ${AFT_ROBOT:-r1}
      AFT_ZENOH_CONFIG: /app/deploy/offboard-tls.json5
      AFT_CONNECT: tls/router:7447
      AFT_LLM_PROVIDER: ${AFT_LLM_PROVIDER:-offline}
      AFT_LLM_BASE_URL: ${AFT_LLM_BASE_URL:-}
      AFT_LLM_MODEL: ${AFT_LLM_MODEL:-}
      # the provider key is a file only this container sees; it never enters a message or a config
      AFT_LLM_API_KEY_FILE: /run/secrets/llm_api_key
    secrets:
      - llm_api_key
    healthcheck:
      <<: *health
      test: ["CMD", "aft-handover", "health", "llm-reasoner"]

  transfer:
    <<: [*service, *offboard-image]
    command: ["python", "-m", "services.transfer"]
    environment:
      AFT_ROBOT: ${AFT_ROBOT:-r1}
      AFT_ZENOH_CONFIG: /app/deploy/offboard-tls.json5
      AFT_CONNECT: tls/router:7447
      AFT_TRANSFER_DEVICE: ${AFT_TRANSFER_DEVICE:-auto}
    healthcheck:
      <<: *health
      test: ["CMD", "aft-handover", "health", "transfer"]
      start_period: 180s

  grasp-planner:
    <<: [*service, *offboard-image]
    command: ["python", "-m", "services.grasp_planner"]
    environment:
      AFT_ROBOT: ${AFT_ROBOT:-r1}
      AFT_ZENOH_CONFIG: /app/deploy/planner-tls.json5
      AFT_CONNECT: tls/router:7447
      AFT_GRASP_SIGNING_KEY: /etc/aft-handover/certs/planner-ed25519.key
    healthcheck:
      <<: *health
      test: ["CMD", "aft-handover", "health", "grasp-planner"]

secrets:
  llm_api_key:
    file: ./deploy/secrets/llm_api_key
