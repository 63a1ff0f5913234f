"""Entry point of the clone: compose the config from conf/ with Hydra and train (rdr/commands/launch.py; installed, the
same is the `rdr-train` command).

    python launch.py                                   # DARC + RDR on 2DNav-v1, demo budget
    python launch.py -m algo=darc,cal beta=0.01,0.001,0.0001 seed=0,1,2
    python launch.py -m experiment=table1 hydra.sweeper.dry_run=true   # what the sweep would run and cost
"""

from pathlib import Path

from rdr.commands.launch import train  # first: it sets OMP_WAIT_POLICY before torch loads

if __name__ == "__main__":
    train(str(Path(__file__).resolve().parent / "conf"))
