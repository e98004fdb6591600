# A reduced AFKD run on a CPU in minutes (README "Distillation"): distils a smoke teacher
#   ortrack synth --layout got10k --out /tmp/synth
#   ortrack distill --teacher /tmp/run/checkpoints/last.safetensors --config configs/smoke_distill.yaml \
#     --data GOT10K=/tmp/synth --output /tmp/distill
# 64 x 64 template, 128 x 128 search (4 x 4 and 8 x 8 tokens), the student has 1 block of width 64 (the smoke teacher has 2).
DATA:
  MAX_SAMPLE_INTERVAL: 200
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
    SAMPLE_PER_EPOCH: 800
  VAL:
    ENABLED: False            # give DATA.VAL.DATASETS_NAME and --data val.NAME=DIR to validate
    DATASETS_NAME: []
    SAMPLE_PER_EPOCH: 64
MODEL:
  PRETRAIN_FILE: ""
  IS_DISTILL: True
  BACKBONE:
    TYPE: deit_tiny_patch16_224
    STRIDE: 16
    EMBED_DIM: 64
    DEPTH: 1
    NUM_HEADS: 2
  HEAD:
    TYPE: CENTER
    NUM_CHANNELS: 64
TRAIN:
  BACKBONE_MULTIPLIER: 0.1
  DROP_PATH_RATE: 0.1
  BATCH_SIZE: 8
  EPOCH: 2
  LR: 0.001
  LR_DROP_EPOCH: 3
  GRAD_CLIP_NORM: 0.1
  NUM_WORKER: 2
  PRINT_INTERVAL: 10
  VAL_EPOCH_INTERVAL: 1
  WEIGHT_DECAY: 0.0001
  SEED: 42
  CHECKPOINT_INTERVAL: 50
  MASKING:
    OPERATOR: cox
    RATIO: 0.3
  ORR:
    ENABLED: True
    GAMMA: 0.0002
  AFKD:
    KD: 0.05                  # the paper's 2e-5 is for batch-32 full-size runs; at this size the
                              # term would be ~1e-5 of the loss and the distance could not fall
    TAU0: 10.0
    RHO: 10.0
    STUDENT_INIT: imagenet    # no PRETRAIN_FILE: a fresh student, far from the teacher at first
TEST:
  SEARCH_SIZE: 128
  TEMPLATE_SIZE: 64
