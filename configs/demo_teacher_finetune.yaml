# Second stage of the bundled demo model's teacher (issue 9): the run of
# demo_teacher.yaml (38 epochs) continued in the same run directory with --resume for
# epochs 39-60: learning rate back up to 3e-4 (dropped 10x after epoch 55) and the
# search scale jitter widened from 0.25 to 0.35, so the model sees more of the
# too-large and too-small search regions that a drifting box produces. Exact command:
#   ortrack train --config configs/demo_teacher_finetune.yaml --data GOT10K=synth-train \
#     --output teacher --resume
# (resume restores the weights, AdamW moments and data position of epoch 38's end).
DATA:
  MAX_SAMPLE_INTERVAL: 100
  SEARCH:
    CENTER_JITTER: 3
    FACTOR: 4.0
    SCALE_JITTER: 0.35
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
  PRETRAIN_FILE: ""           # no ImageNet weights on this machine: random init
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
  BACKBONE_MULTIPLIER: 1.0    # the reference's 0.1 protects ImageNet weights; ours start random
  DROP_PATH_RATE: 0.0         # a short run from scratch under-fits, it does not over-fit
  BATCH_SIZE: 16
  EPOCH: 60
  LR: 0.0003
  LR_DROP_EPOCH: 55
  GRAD_CLIP_NORM: 0.1
  NUM_WORKER: 1
  PRINT_INTERVAL: 20
  VAL_EPOCH_INTERVAL: 1
  WEIGHT_DECAY: 0.0001
  SEED: 42
  CHECKPOINT_INTERVAL: 200
  MASKING:
    OPERATOR: cox
    RATIO: 0.3
  ORR:
    ENABLED: True
    GAMMA: 0.0002
TEST:
  SEARCH_SIZE: 128
  TEMPLATE_SIZE: 64
