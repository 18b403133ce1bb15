import logging

import pytest
import torch

logging.getLogger("torchrl").setLevel(logging.WARNING)
torch.set_num_threads(2)


@pytest.fixture
def tiny_wm_config():
    from dinowm_rl.models import WorldModelConfig

    return WorldModelConfig(emb_dim=8, num_patches=4, history=3, action_dim=4, proprio_dim=2,
                            depth=2, heads=2, dim_head=4, mlp_dim=16, dropout=0.0)
