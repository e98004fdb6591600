# The ablation study's teacher recipe (docs/ablations.md). Every teacher variant is this
# file with one factor changed by `--set` (see study.json): the demo teacher's
# architecture (4 blocks of width 128, 2 heads, 64/128 px crops, head 64 channels),
# random initialisation from seed 42, 6144 steps of batch 16 (24 epochs of 4096 pairs) on
# synthetic GOT-10k-layout scenes of seed 1000 (never an evaluation seed), AdamW lr 5e-4
# dropped 10x after epoch 22. Epochs 1-18 are the shared warmup (study.json
# `teacher_warmup`: this file without ORR), epochs 19-24 each variant's own.
# ORR uses gamma 2e-4 at sigma 0.3; the operator is the ablated factor.
DATA:
  MAX_SAMPLE_INTERVAL: 100
  SEARCH:
    CENTER_JITTER: 3
    FACTOR: 4.0
    SCALE_JITTER: 0.25
    SIZE: 128
  TEMPLATE:
    CENTER_JITTER: 0
    FACTOR: 2.0
    SCALE_JITTER: 0
    SIZE: 64
  TRAIN:
    DATASETS_NAME: [GOT10K]
    DATASETS_RATIO: [1]
    SAMPLE_PER_EPOCH: 4096
  VAL:
    ENABLED: False
    DATASETS_NAME: []
    SAMPLE_PER_EPOCH: 64
MODEL:
  PRETRAIN_FILE: ""
  BACKBONE:
    TYPE: deit_tiny_patch16_224
    STRIDE: 16
    EMBED_DIM: 128
    DEPTH: 4
    NUM_HEADS: 2
  HEAD:
    TYPE: CENTER
    NUM_CHANNELS: 64
TRAIN:
  BACKBONE_MULTIPLIER: 1.0
  DROP_PATH_RATE: 0.0
  BATCH_SIZE: 16
  EPOCH: 24
  LR: 0.0005
  LR_DROP_EPOCH: 22
  GRAD_CLIP_NORM: 0.1
  NUM_WORKER: 1
  PRINT_INTERVAL: 32
  VAL_EPOCH_INTERVAL: 1
  WEIGHT_DECAY: 0.0001
  SEED: 42
  CHECKPOINT_INTERVAL: 512
  MASKING:
    OPERATOR: cox
    RATIO: 0.3
  ORR:
    ENABLED: True
    GAMMA: 0.0002
TEST:
  SEARCH_SIZE: 128
  TEMPLATE_SIZE: 64
