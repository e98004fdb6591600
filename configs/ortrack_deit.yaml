# ORTrack-DeiT teacher: the paper's settings (section 4.1) in the reference schema
# (experiments/ortrack/deit_tiny_patch16_224.yaml) plus ortrack's additions.
# Run: ortrack train --config configs/ortrack_deit.yaml --data GOT10K_vottrain=/data/got10k \
#        --data LASOT=/data/lasot --data COCO17=/data/coco --data TRACKINGNET=/data/trackingnet \
#        --set MODEL.PRETRAIN_FILE=/models/deit_tiny_patch16_224-a1311bcf.pth --output runs/deit
DATA:
  MAX_SAMPLE_INTERVAL: 200
  MEAN: [0.485, 0.456, 0.406]
  STD: [0.229, 0.224, 0.225]
  SEARCH:
    CENTER_JITTER: 3
    FACTOR: 4.0
    SCALE_JITTER: 0.25
    SIZE: 256
    NUMBER: 1
  TEMPLATE:
    CENTER_JITTER: 0
    FACTOR: 2.0
    SCALE_JITTER: 0
    SIZE: 128
  TRAIN:
    DATASETS_NAME: [LASOT, GOT10K_vottrain, COCO17, TRACKINGNET]
    DATASETS_RATIO: [1, 1, 1, 1]
    SAMPLE_PER_EPOCH: 60000
  VAL:
    DATASETS_NAME: [GOT10K_votval]
    DATASETS_RATIO: [1]
    SAMPLE_PER_EPOCH: 10000
MODEL:
  PRETRAIN_FILE: ""           # DeiT-tiny ImageNet .pth ({'model': state_dict})
  IS_DISTILL: False
  EXTRA_MERGER: False
  RETURN_INTER: False
  BACKBONE:
    TYPE: deit_tiny_patch16_224
    STRIDE: 16
    POS_EMBED_INIT: zero      # reference; `imagenet` = bicubic from the ImageNet pos_embed
  HEAD:
    TYPE: CENTER
    NUM_CHANNELS: 256
TRAIN:
  BACKBONE_MULTIPLIER: 0.1
  DROP_PATH_RATE: 0.0         # the reference never passes a rate to its backbone: no stochastic depth
  BATCH_SIZE: 32
  EPOCH: 300
  GIOU_WEIGHT: 2.0
  L1_WEIGHT: 5.0
  GRAD_CLIP_NORM: 0.1
  LR: 0.0004                  # reference configs; the paper's text says 4e-5
  LR_DROP_EPOCH: 240
  NUM_WORKER: 8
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
  SEARCH_SIZE: 256
  TEMPLATE_FACTOR: 2.0
  TEMPLATE_SIZE: 128
