"""Write a small copy of a saved SB3 model that acts exactly like it (optimizer state dropped, critic
zeroed), e.g. the committed ``agents/models/ppo_coverage_decay.zip``:

    python scripts/export_model.py runs/ppo_decay_s0/model.zip agents/models/ppo_coverage_decay.zip
"""

import argparse

from clarity_gym.training import export_for_acting


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("src")
    p.add_argument("dst")
    p.add_argument("--algo", default="ppo", choices=["ppo", "sac"])
    a = p.parse_args(argv)
    out = export_for_acting(a.src, a.dst, a.algo)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB)")


if __name__ == "__main__":
    main()
