"""``python -m zoo_plugin.train``: ``python -m rl_zoo3.train`` with pcpo/grpcpo registered.

Same arguments as the zoo's command. Needed only where the ``.pth`` hook is not installed (an
editable install); with ``pip install .`` the zoo's own command works as typed.
Uses one torch thread unless ``--num-threads`` says otherwise (faster on CPU for these small networks).
"""

from __future__ import annotations

from zoo_plugin import run_zoo_command


def main() -> None:
    run_zoo_command("train")


if __name__ == "__main__":
    main()
