$schema: "https://json-schema.org/draft/2020-12/schema"
description: tritex workflow configuration (config.yaml)
type: object
additionalProperties: false
required: [categories]
$defs:
  pair:
    type: array
    items: {type: number}
    minItems: 2
    maxItems: 2
  name:
    description: every name that becomes part of a path (categories, assets, scenes, scene parts); no '/', never '.' or '..'
    type: string
    pattern: "^[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}$"
  path:
    description: "a file the config names: no '{' or '}', which Snakemake would read as a wildcard in a rule's input and then track another file (docs/robustness.md)"
    type: string
    pattern: "^[^{}]*$"
  asset_map:
    type: object
    additionalProperties: {$ref: "#/$defs/path", minLength: 1}
    propertyNames: {$ref: "#/$defs/name"}
properties:
  preset:
    type: string
    enum: [cpu, paper]
    description: named parameter set; cpu is the 2-core default, paper the paper's sizes (GPU)
  seed:
    type: integer
    minimum: 0
  categories:
    type: object
    minProperties: 1
    propertyNames: {$ref: "#/$defs/name"}
    additionalProperties:
      type: object
      additionalProperties: false
      required: [sources]
      properties:
        sources: {$ref: "#/$defs/asset_map"}
        targets: {$ref: "#/$defs/asset_map"}
        kind: {$ref: "#/$defs/name", description: "what the category holds (quadrupeds, humanoids, fish, birds, ...), which picks correspond.learned's auto checkpoint; default: the category's name"}
  assets:
    type: object
    description: optional per-asset overrides
    propertyNames: {$ref: "#/$defs/name"}
    additionalProperties:
      type: object
      additionalProperties: false
      properties:
        rotate_x: {type: number}
        rotate_y: {type: number}
        rotate_z: {type: number}
  scenes:
    type: object
    propertyNames: {$ref: "#/$defs/name"}
    additionalProperties:
      type: object
      additionalProperties: false
      required: [file, assign]
      properties:
        file: {$ref: "#/$defs/path"}
        assign:
          type: object
          additionalProperties: {type: string, pattern: "^[^/]+/[^/]+$"}
  simplify:
    type: object
    additionalProperties: false
    properties:
      faces: {type: integer, minimum: 4}
  augment:
    type: object
    additionalProperties: false
    properties:
      count: {type: integer, minimum: 0, maximum: 64}
      scale: {$ref: "#/$defs/pair"}
      rotation_deg: {type: number, minimum: 0, maximum: 180}
      anisotropic: {type: boolean}
  features:
    type: object
    additionalProperties: false
    properties:
      backend:
        oneOf:
          - {type: string, enum: [geometric, multiview, dino, diff3f]}
          - type: array
            minItems: 1
            items: {type: string, enum: [geometric, multiview, dino, diff3f]}
      weights:
        type: object
        additionalProperties: {$ref: "#/$defs/path"}
      dims: {type: integer, minimum: 1}
      views: {type: integer, minimum: 1}
      view_size: {type: integer, minimum: 16}
  triplane:
    type: object
    additionalProperties: false
    properties:
      resolution: {type: integer, minimum: 8, maximum: 1024}  # tritex.model.checkpoint.MAX_RESOLUTION: what transfer builds from a checkpoint
      pe_frequencies: {type: integer, minimum: 0}
  model:
    type: object
    additionalProperties: false
    properties:
      channels: {type: integer, minimum: 1}
      out_channels: {type: integer, minimum: 1}
      unet_channels:
        type: array
        items: {type: integer, minimum: 1}
        minItems: 2
        maxItems: 2
      groups: {type: integer, minimum: 1}
      mlp_hidden: {type: integer, minimum: 1}
      head: {type: string, enum: [colour, source_point]}  # colour: regress RGB (the paper); source_point: predict the source point, copy its texel
  train:
    type: object
    additionalProperties: false
    properties:
      steps: {type: integer, minimum: 1}
      views_per_step: {type: integer, minimum: 1}
      view_size: {type: integer, minimum: 8}
      view_bank: {type: integer, minimum: 1}
      lr_network: {type: number, exclusiveMinimum: 0}
      lr_mlp: {type: number, exclusiveMinimum: 0}
      appearance_loss: {type: string, enum: [none, gradient, ssim, gram, splice]}
      appearance_weight: {type: number, minimum: 0}
      appearance_weights: {$ref: "#/$defs/path"}
      use_mse: {type: boolean}
      augment: {type: boolean}
      aug_scale: {$ref: "#/$defs/pair"}
      aug_rotation_deg: {type: number, minimum: 0}
      aug_translation: {type: number, minimum: 0}
      checkpoint_every: {type: integer, minimum: 1}
      device: {type: string}
      precision: {type: string, enum: [auto, fp32, bf16]}  # of the triplane network's convs; auto: bf16 on CPUs with native bf16
  bake:
    type: object
    additionalProperties: false
    properties:
      size: {type: integer, minimum: 16, maximum: 8192}
      mode: {type: string, enum: [texture, vertex]}
      gutter: {type: integer, minimum: 0}
      uv_mode: {type: string, enum: [auto, own, xatlas]}
  correspond:
    type: object
    additionalProperties: false
    properties:
      learned:
        type: string
        enum: [auto, none, smal, dt4d]
        description: "the learned start's descriptor, a spectral map beside the axiomatic one: ULRSSM's learned features from the checkpoint of the category's kind (auto) or a named checkpoint (smal, dt4d); none for the feature file's axiomatic channels alone"
  transfer:
    type: object
    additionalProperties: false
    properties:
      method:
        type: string
        enum: [network, nn, fmap]
        description: "colour field of the results in results/transfer: network (the paper's), nn (nearest in feature space), fmap (copied through a dense correspondence)"
      compare:
        type: array
        items: {type: string, enum: [network, nn, fmap]}
        uniqueItems: true
        description: "more methods run beside `method`, into results/compare/{method}/, scored and shown side by side"
      align:
        type: string
        enum: [auto, none]
        description: "auto aligns each target to its source's frame (similarity fit of the correspondence) before network and nn"
      palette:
        type: string
        enum: [source, none]
        description: source snaps the network's colours to the source's own when it has at most 256 distinct ones; none keeps them as regressed
  limits:
    type: object
    description: caps on input assets; over a cap an asset is refused, or simplified with a warning
    additionalProperties: false
    properties:
      max_faces: {type: integer, minimum: 4}
      max_texture_size: {type: integer, minimum: 1}
      max_file_mb: {type: number, exclusiveMinimum: 0}
      on_exceed: {type: string, enum: [refuse, simplify]}
      max_texture_pixels: {type: integer, minimum: 1, description: "decoded base colour pixels of one asset, all its textures together; checked from image headers, refused whatever on_exceed says"}
      max_images: {type: integer, minimum: 1, description: "images one glTF file may declare"}
      max_instanced_faces: {type: integer, minimum: 4, description: "faces once every instance is expanded, refused from the header even with on_exceed simplify (with refuse, max_faces applies first)"}
  batch:
    type: object
    description: "whole datasets: above min_targets targets, the per-target stages run as one job per chunk of about `targets` targets"
    additionalProperties: false
    properties:
      targets: {type: integer, minimum: 1, description: "targets per chunk, about (a chunk is a hash of the name; chunks double as the dataset does)"}
      min_targets: {type: integer, minimum: 0, description: "chunking starts above this many targets (0: always)"}
  report:
    type: object
    additionalProperties: false
    properties:
      targets: {type: integer, minimum: 0, description: "targets of each category shown in the gallery, with their pictures (the first by name)"}
  evaluation:
    type: object
    additionalProperties: false
    properties:
      size: {type: integer, minimum: 32}
      inception_weights: {$ref: "#/$defs/path", description: "torchvision inception_v3_google-0cc3c7bd.pth, for SIFID"}
      clip_weights: {$ref: "#/$defs/path", description: "local CLIP model directory (transformers), for CLIP similarity"}
      ground_truth:
        type: object
        description: "target asset -> textured ground-truth mesh (original frame), for PSNR/SSIM/dE"
        propertyNames: {$ref: "#/$defs/name"}
        additionalProperties: {$ref: "#/$defs/path"}
