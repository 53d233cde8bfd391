# This project's 10-class labelling ontology -> offroad6 (docs/formats.md, "Ontologies and remaps").
name: ours10
source: ours10
target: offroad6
mapping:
  ground: [ground, trail]
  grass: [grass]
  # Trunks are vegetation in the paper's evaluation, although a trunk is a hard obstacle
  # for the vehicle; the 10-class labels keep the distinction for mapping.
  vegetation: [trunk, dry_vegetation, lush_vegetation]
  obstacle: [obstacle, log]
  water: [water]
  sky: [sky]
layout:
  kind: dataset_folder                # SRC is a dataset folder in the ours10 ontology
