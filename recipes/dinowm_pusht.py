"""DINO-WM on PushT: the mission's main command, a shortcut to ``recipes/dinowm.py env=pusht``.

    python recipes/dinowm_pusht.py                      # quick preset: a 2-core CPU in minutes
    python recipes/dinowm_pusht.py preset=paper         # the paper's sizes (GPU)
    python recipes/dinowm_pusht.py encoder.weights=/path/dinov2_vits14_pretrain.pth planner.optim_steps=10

Outputs in ``out_dir``: results.json, planning.gif (episodes beside their goals), losses.png,
checkpoints/ (last.pt, world_model.safetensors + .json). See recipes/dinowm.py for the stages.
"""
from __future__ import annotations

import sys
from pathlib import Path

from dinowm_rl.runtime import reexec_with_tuned_malloc

if __name__ == "__main__":  # first: a restart (CPU allocator setting, dinowm_rl/runtime.py) then repeats no import
    reexec_with_tuned_malloc()
    from dinowm_rl.command_line import check_overrides as check_command_line  # light: no torch yet

    check_command_line(Path(__file__).resolve().parent / "conf", sys.argv[1:])  # a typo is one line and exit 2 before the imports

sys.path.insert(0, str(Path(__file__).resolve().parent))
from dinowm import check_overrides, main, run  # noqa: E402  (the generic recipe; PushT is its default env)


__all__ = ["check_overrides", "main", "run"]

if __name__ == "__main__":
    main()
