# The paper's model: Segmenter with a ViT-S/16 encoder pre-trained on ImageNet-21k (augreg,
# fine-tuned on ImageNet-1k), 2-block mask transformer decoder (docs/training.md, "Models and
# checkpoints"; the checkpoint format: docs/formats.md, "Checkpoints").
# n_cls comes from the ontology of the training data.
encoder: vit_small_patch16_384.augreg_in21k_ft_in1k
# The grid the position embeddings are built for: 512x512 crops of the paper's training.
# Other input sizes resize them bilinearly.
image_size: [512, 512]
dropout: 0.0
drop_path_rate: 0.1
decoder_layers: 2
decoder_dropout: 0.1
decoder_drop_path_rate: 0.0
# The augreg ViTs are trained on inputs normalised with mean = std = 0.5.
mean: [0.5, 0.5, 0.5]
std: [0.5, 0.5, 0.5]
# true: timm's weights for the encoder name (downloaded by timm where a network exists);
# a path: a local .npz (timm's JAX format), .safetensors or .pth; false: from scratch.
pretrained: true
