# The frame itself (no weights): blurred, average-pooled to grid x grid, one 3 * grid^2 token per frame
# (or patch tokens). Nothing to download, the same on every machine; docs/evaluation.md section 7f measures it.
name: pixels
resolution: 64       # the frames are resized to this first
weights: none        # none (random means the same here: there are no weights)
grid: 16             # output side: the token has 3 * grid^2 = 768 entries
blur: 8.0            # Gaussian std in pixels of `resolution` (0: none); widens the goal distance's basin
patch: 0             # 0: the grid as one token; else (grid / patch)^2 tokens of 3 * patch^2 (patch x patch blocks of cells)
mean: [0.5, 0.5, 0.5]
std: [0.5, 0.5, 0.5]
batch_size: 256      # frames per forward when building the latent cache
cache: true          # encode every frame once to disk (false: on the fly)
