# IRIS-style baseline: a VQ tokenizer (grid x grid tokens per frame) and a GPT-style transformer
# predicting the next frame's tokens one by one (dinowm_rl/models/iris.py). CPU-sized by default.
name: iris
history: 3         # frames of context
grid: 4            # tokens per frame side: K = 16
codes: 512         # codebook size
code_dim: 64
channels: 32       # tokenizer conv width
dim: 128           # transformer width
depth: 2
heads: 4
commitment: 0.25
