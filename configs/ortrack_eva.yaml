# ORTrack-Eva teacher: the paper's settings in the reference schema
# (experiments/ortrack/eva02_tiny_patch14_224.yaml) plus ortrack's additions: EVA-02-tiny,
# patch 14, 112 / 224 px crops (8x8 + 16x16 tokens), head 192 channels.
# Run: ortrack train --config configs/ortrack_eva.yaml --data GOT10K_vottrain=/data/got10k \
#        --data LASOT=/data/lasot --data COCO17=/data/coco --data TRACKINGNET=/data/trackingnet \
#        --set MODEL.PRETRAIN_FILE=/models/eva02_tiny_patch14_224.pth --output runs/eva
DATA:
  MAX_SAMPLE_INTERVAL: 200
  MEAN: [0.485, 0.456, 0.406]
  STD: [0.229, 0.224, 0.225]
  SEARCH:
    CENTER_JITTER: 3
    FACTOR: 4.0
    SCALE_JITTER: 0.25
    SIZE: 224
    NUMBER: 1
  TEMPLATE:
    CENTER_JITTER: 0
    FACTOR: 2.0
    SCALE_JITTER: 0
    SIZE: 112
  TRAIN:
    DATASETS_NAME: [LASOT, GOT10K_vottrain, COCO17, TRACKINGNET]
    DATASETS_RATIO: [1, 1, 1, 1]
    SAMPLE_PER_EPOCH: 60000
  VAL:
    DATASETS_NAME: [GOT10K_votval]
    DATASETS_RATIO: [1]
    SAMPLE_PER_EPOCH: 10000
MODEL:
  PRETRAIN_FILE: ""           # timm EVA-02-tiny state dict (.pth; float16 or float32); the reference
                              # always loads the authors' eva02_Ti_pt_in21k_p14.pt, ignoring this key
  IS_DISTILL: False
  EXTRA_MERGER: False
  RETURN_INTER: False
  BACKBONE:
    TYPE: eva02_tiny_patch14_224
    STRIDE: 14
    POS_EMBED_INIT: zero      # reference (pos_embed_z/x are not in the file); `imagenet` = bicubic from its pos_embed
  HEAD:
    TYPE: CENTER
    NUM_CHANNELS: 192
TRAIN:
  BACKBONE_MULTIPLIER: 0.1
  DROP_PATH_RATE: 0.0         # the reference's YAML says 0.1, but it never passes it to Eva: no stochastic depth
  BATCH_SIZE: 32
  EPOCH: 300
  GIOU_WEIGHT: 2.0
  L1_WEIGHT: 5.0
  GRAD_CLIP_NORM: 0.1
  LR: 0.0004                  # reference configs; the paper's text says 4e-5
  LR_DROP_EPOCH: 240
  NUM_WORKER: 10
  OPTIMIZER: ADAMW
  PRINT_INTERVAL: 50
  SCHEDULER:
    TYPE: step
    DECAY_RATE: 0.1
  VAL_EPOCH_INTERVAL: 20
  WEIGHT_DECAY: 0.0001
  AMP: False
  SEED: 42
  MASKING:
    OPERATOR: cox             # m_C; `uniform` = m_U, `none`
    RATIO: 0.3
  ORR:
    ENABLED: True
    GAMMA: 0.0002
TEST:
  EPOCH: 300
  SEARCH_FACTOR: 4.0
  SEARCH_SIZE: 224
  TEMPLATE_FACTOR: 2.0
  TEMPLATE_SIZE: 112
