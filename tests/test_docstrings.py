"""The `Examples:` blocks of public classes run as written."""
import doctest
import importlib

import pytest

MODULES = [
    "dinowm_rl.registry", "dinowm_rl.data.windows", "dinowm_rl.data.normalization", "dinowm_rl.models.predictor",
    "dinowm_rl.models.world_model", "dinowm_rl.model_env", "dinowm_rl.envs.pusht", "dinowm_rl.envs.registry",
    "dinowm_rl.encoders.dinov2", "dinowm_rl.envs.base", "dinowm_rl.envs.point", "dinowm_rl.data.collection",
    "dinowm_rl.evaluation.cells", "dinowm_rl.models.tdmpc2", "dinowm_rl.evaluation.stats",
    "dinowm_rl.evaluation.protocol", "dinowm_rl.evaluation.tables", "dinowm_rl.evaluation.compare", "dinowm_rl.command_line", "dinowm_rl.runtime",
]


@pytest.mark.parametrize("name", MODULES)
def test_examples_run(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
