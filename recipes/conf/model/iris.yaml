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
normalized_codes: true    # l2-normalised codes and encoder vectors (cosine VQ, as ViT-VQGAN)
restart_dead_codes: 20    # every 20 training steps, codes no frame used move onto encoder vectors (0: never); plain VQ collapsed to one code on PushT quick
restart_until: 200         # ... but only in the first 200 training steps: a restart renames tokens, so later ones scramble the transformer's targets (0: never stop)
