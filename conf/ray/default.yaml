# Ray for the rollout workers (rollout_workers/ray_session.py: RayConfig mirrors every field).
address: null              # null: start a local instance in this process | auto: the cluster on this machine | host:port or ray://host:port
num_cpus: null             # CPUs the local instance offers; null: the machine's count
object_store_fraction: 0.1 # local object store as a fraction of RAM (Ray's own default is 0.3)
object_store_mb: null      # local object store in MiB (wins over the fraction; >= 80)
temp_dir: null             # absolute folder for Ray's session files (keep it short: socket paths); null: /tmp/ray
namespace: narrowpass      # Ray namespace of the actors
timeout_s: 600.0           # bound on a worker's sync or rollout call; a worker past it counts as hung and is replaced
start_timeout_s: 600.0     # bound on a worker's start (loading the model takes longer than a step)
log_to_driver: true        # forward the workers' stdout / stderr to this process
