"""``python -m zoo_plugin.train``: ``python -m rl_zoo3.train`` with pcpo/grpcpo registered.

Same arguments as the zoo's command. Needed only where the ``.pth`` hook is not installed (an
editable install); with ``pip install .`` the zoo's own command works as typed.
Uses one torch thread unless ``--num-threads`` says otherwise (faster on CPU, see SPEC speed facts).
"""

from __future__ import annotations

import sys


def main() -> None:
    import torch as th

    if "--num-threads" not in sys.argv:
        th.set_num_threads(1)
    import zoo_plugin

    zoo_plugin.register()
    from rl_zoo3.train import train

    train()


if __name__ == "__main__":
    main()
