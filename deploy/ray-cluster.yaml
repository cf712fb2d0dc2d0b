# A Ray cluster for evac's localization replicas on machines you already have (Ray's on-prem provider):
# one head node that also runs the master (`evac serve --backend ray`), worker nodes that run replicas.
#   ray up deploy/ray-cluster.yaml          # start (or update) the cluster over SSH
#   ray attach deploy/ray-cluster.yaml      # a shell on the head node
#   ray down deploy/ray-cluster.yaml        # stop it
# Every node runs the evac image (Dockerfile), with the map bundle at the same path (/maps).
# See docs/deployment.md.
cluster_name: evac

provider:
  type: local
  head_ip: 10.0.0.10                 # the master's machine
  worker_ips: [10.0.0.11, 10.0.0.12]  # localization machines

auth:
  ssh_user: evac
  # ssh_private_key: ~/.ssh/id_ed25519

docker:
  image: evac:latest                 # built from the Dockerfile and pushed to your registry (or loaded on each node)
  container_name: evac
  pull_before_run: false
  run_options:
    - --ulimit nofile=65536:65536
    - -v /srv/evac/maps:/maps:ro     # the same map bundles on every node
    - -p 8000:8000                   # the master's port (used on the head node only)

max_workers: 2
upscaling_speed: 1.0
idle_timeout_minutes: 5

# the replicas need one CPU each: keep one core of the head for the master
head_start_ray_commands:
  - ray stop
  - ulimit -n 65536; ray start --head --port=6379 --num-cpus=1 --include-dashboard=false --autoscaling-config=~/ray_bootstrap_config.yaml
worker_start_ray_commands:
  - ray stop
  - ulimit -n 65536; ray start --address=$RAY_HEAD_IP:6379

# the master, once the cluster is up (one per building):
#   ray exec deploy/ray-cluster.yaml --tmux "evac serve --backend ray --ray-address auto --replicas 4 \
#       --floorplan /maps/building/map.yaml --map /maps/building --host 0.0.0.0 --port 8000"
