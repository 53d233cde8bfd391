# A tiny Segmenter that trains on a laptop CPU in seconds: 2 encoder blocks, width 64,
# patch 8. Same architecture as the paper's model, only smaller; for tests and the demo.
encoder: vit_tiny_patch16_224
encoder_kwargs:
  embed_dim: 64
  depth: 2
  num_heads: 2
  patch_size: 8
  mlp_ratio: 4.0
image_size: [32, 32]
dropout: 0.0
drop_path_rate: 0.0
decoder_layers: 2
decoder_dropout: 0.0
decoder_drop_path_rate: 0.0
mean: [0.5, 0.5, 0.5]
std: [0.5, 0.5, 0.5]
pretrained: false
