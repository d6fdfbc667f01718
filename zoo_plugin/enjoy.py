"""``python -m zoo_plugin.enjoy``: ``python -m rl_zoo3.enjoy`` with pcpo/grpcpo registered (same arguments)."""

from __future__ import annotations

import sys


def main() -> None:
    import torch as th

    if "--num-threads" not in sys.argv:
        th.set_num_threads(1)
    import zoo_plugin

    zoo_plugin.register()
    from rl_zoo3.enjoy import enjoy

    enjoy()


if __name__ == "__main__":
    main()
