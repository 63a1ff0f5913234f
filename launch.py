"""Entry point: compose the config with Hydra and hand it to the shared training loop.

    python launch.py                                   # DARC + RDR on 2DNav-v1, demo budget
    python launch.py -m algo=darc,cal beta=0.01,0.001,0.0001 seed=0,1,2
"""

import hydra

import rdr.config
import rdr.train

rdr.config.register()


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg) -> float:
    return rdr.train.run(cfg)


if __name__ == "__main__":
    main()
