# navkf with a Zenoh router, over mutual TLS with access control (docs/deployment.md).
#
#   sh docker/make-certs.sh docker/certs          # a demo PKI: car1, car2 (your own CA in production)
#   docker compose -f docker/compose.yaml build
#   docker compose -f docker/compose.yaml up -d router navkf echo
#   docker compose -f docker/compose.yaml logs -f echo
#   NAVKF_REPLAY_LOG=navkf-car1-....mcap docker compose -f docker/compose.yaml run --rm replay
#
# Not run by this repository's CI (no container engine there); tests/deploy/test_container.py
# validates this file against the Compose Specification schema and checks that every navkf
# command below is one the test suite runs.
name: navkf

services:
  router:
    # the official Zenoh router image (zenohd), same release as the eclipse-zenoh the tests use
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/zenoh/zenohd.json5"]
    volumes:
      - ./zenohd.json5:/etc/zenoh/zenohd.json5:ro
      - ./certs/router:/etc/zenoh/certs:ro
    networks: [navkf]
    # no `ports:`: reachable from this compose network only. To serve other hosts, publish
    # 7447 on one host address, e.g. "10.0.0.5:7447:7447" (TLS and the ACL still apply).
    restart: unless-stopped

  navkf:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: navkf:0.1.0
    depends_on: [router]
    environment:
      NAVKF_VEHICLE: car1
    volumes:
      - ./navkf.toml:/etc/navkf/navkf.toml:ro
      - ./certs/service-car1:/etc/navkf/certs:ro   # CN navkf-service-car1: navkf/car1/** only
      - navkf-logs:/var/lib/navkf
    networks: [navkf]
    init: true                  # a tiny init as PID 1 forwards SIGTERM: the log is finished
    stop_grace_period: 30s
    read_only: true             # writes only to the navkf-logs volume
    cap_drop: [ALL]
    security_opt: ["no-new-privileges:true"]
    restart: unless-stopped
    # CAN sources (SocketCAN): the container needs a CAN interface in its network namespace.
    #  * host network: `network_mode: host` (drop `networks:`), connect to the router at its
    #    published host address; the container then sees every host interface (can0...).
    #  * vxcan (keeps the container's own namespace): on the host,
    #      ip link add vxcan0 type vxcan peer name vxcan1
    #      ip link set vxcan1 netns $(docker inspect -f '{{.State.Pid}}' navkf-navkf-1)
    #      ip link set vxcan0 up; nsenter -t <pid> -n ip link set vxcan1 up
    #      cangw -A -s can0 -d vxcan0 -e; cangw -A -s vxcan0 -d can0 -e
    #    and use channel = "vxcan1" in the source's table (no extra capability needed).

  # A second vehicle: the same image, another [vehicle] name and its own certificate (the
  # router's ACL lets navkf-service-car2 use navkf/car2/** only). `docker compose --profile
  # fleet up -d`.
  navkf-car2:
    image: navkf:0.1.0
    profiles: [fleet]
    depends_on: [router]
    environment:
      NAVKF_VEHICLE: car2
    volumes:
      - ./navkf.toml:/etc/navkf/navkf.toml:ro
      - ./certs/service-car2:/etc/navkf/certs:ro
      - navkf-logs:/var/lib/navkf
    networks: [navkf]
    init: true
    read_only: true
    cap_drop: [ALL]
    security_opt: ["no-new-privileges:true"]
    restart: unless-stopped

  # Every vehicle's estimates, one JSON line each with its "vehicle" (a viewer identity: the
  # router lets it read, never put).
  echo:
    image: navkf:0.1.0
    depends_on: [router]
    entrypoint: ["navkf", "echo"]
    command:
      - --connect
      - tls/router:7447
      - --mode
      - client
      - --tls-root-ca
      - /etc/navkf/certs/ca.pem
      - --tls-cert
      - /etc/navkf/certs/viewer.pem
      - --tls-key
      - /etc/navkf/certs/viewer.key
      - --connect-timeout
      - "30"
      - --key
      - navkf/*/estimate
      - --json
      - --timeout
      - "0"
    volumes:
      - ./certs/viewer:/etc/navkf/certs:ro
    networks: [navkf]
    read_only: true
    cap_drop: [ALL]
    security_opt: ["no-new-privileges:true"]
    restart: unless-stopped
    healthcheck:
      disable: true             # a subscriber: the image's check is for the service

  # Re-run a recorded log through the estimator and compare every estimate (exit 0: identical).
  replay:
    image: navkf:0.1.0
    profiles: [tools]
    entrypoint: ["navkf", "replay"]
    command: ["--verify", "/var/lib/navkf/logs/${NAVKF_REPLAY_LOG:?name of a log in navkf-logs}"]
    volumes:
      - navkf-logs:/var/lib/navkf:ro
    network_mode: none
    read_only: true
    cap_drop: [ALL]
    security_opt: ["no-new-privileges:true"]
    healthcheck:
      disable: true

networks:
  navkf:
    driver: bridge

volumes:
  navkf-logs:
