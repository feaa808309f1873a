"""Helpers shared by ``train.py`` and ``evaluate.py``."""

from __future__ import annotations

import sys
from pathlib import Path

HINT = ("hint: `python {script} --help` lists the config groups and their options; "
        "a key that is not in the config needs a leading '+' (e.g. +model.my_key=1); "
        "see configs/ for every option")


def check_overrides(config_dir: str | Path, config_name: str, argv=None) -> None:
    """Compose the config once with the command-line overrides before Hydra runs, so an
    unknown key or group option fails fast with Hydra's message plus our hint (exit 2).

    Sweeps (``-m``) and Hydra's own flags are left to Hydra.

    Args:
        config_dir: the ``configs/`` folder.
        config_name: ``"train"`` or ``"evaluate"``.
        argv: the command-line arguments (default ``sys.argv[1:]``).
    """
    argv = sys.argv[1:] if argv is None else argv
    if any(a.startswith("-") for a in argv):
        return
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    overrides = [a for a in argv if not a.startswith("hydra.") and not a.startswith("hydra/")]
    try:
        with initialize_config_dir(str(Path(config_dir).resolve()), version_base="1.3"):
            compose(config_name, overrides=overrides)
    except Exception as err:  # noqa: BLE001 -- Hydra raises several unrelated error types
        msg = str(err).strip()
        print(f"error composing the '{config_name}' config: {msg}", file=sys.stderr)
        print(HINT.format(script=Path(sys.argv[0]).name), file=sys.stderr)
        sys.exit(2)
    finally:
        GlobalHydra.instance().clear()
