# @package hydra.launcher
# SLURM through submitit: `nnaug -m hydra/launcher=slurm ...` (needs `pip install ".[sweep]"`; README: Sweeps).
# Edit the fields below for your cluster, or override any of them on the command line
# (`hydra.launcher.partition=gpu`). Every field of submitit's SlurmQueueConf can be set here; anything sbatch
# takes that is not one of them goes in additional_parameters.
defaults:
  - submitit_slurm
  - _self_

partition: null          # your partition (sbatch --partition); null: the cluster's default
account: null            # account charged for the jobs, where the cluster needs one (--account)
qos: null                # quality of service (--qos)
timeout_min: 30          # wall-clock limit of one run (min); a 45 s fig7 run with its baseline takes well under 1
cpus_per_task: 1         # one run uses one core (sim.threads: 1)
mem_gb: 4                # memory of one run (GB); a fig7 run needs about 0.5
gpus_per_node: null      # the loop runs on the CPU (sim.device: cpu)
array_parallelism: 64    # most runs of the sweep running at once
setup: null              # shell lines run before each job, e.g. ["module load python/3.11", "source .venv/bin/activate"]
additional_parameters: {}  # other sbatch options, e.g. {mail-type: END, mail-user: you@example.org}
