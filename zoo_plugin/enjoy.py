"""``python -m zoo_plugin.enjoy``: ``python -m rl_zoo3.enjoy`` with pcpo/grpcpo registered (same arguments)."""

from __future__ import annotations

from zoo_plugin import run_zoo_command


def main() -> None:
    run_zoo_command("enjoy")


if __name__ == "__main__":
    main()
