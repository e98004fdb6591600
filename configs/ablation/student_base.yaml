# The ablation study's student recipe (docs/ablations.md): a 2-block student (half the
# teacher's 4, as the paper's 6 of 12) distilled from the teacher_mC variant, initialised
# from the teacher's first 2 blocks and head, 1280 steps of batch 16 on the teachers' data,
# lr 3e-4 dropped 10x after epoch 4, ORR as the teacher (m_C, sigma 0.3). The
# distillation term is the ablated factor (study.json): none (KD 0), plain KD (RHO 0) or
# AFKD (RHO 10).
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
  IS_DISTILL: True
  BACKBONE:
    TYPE: deit_tiny_patch16_224
    STRIDE: 16
    EMBED_DIM: 128
    DEPTH: 2
    NUM_HEADS: 2
  HEAD:
    TYPE: CENTER
    NUM_CHANNELS: 64
TRAIN:
  BACKBONE_MULTIPLIER: 1.0
  DROP_PATH_RATE: 0.0
  BATCH_SIZE: 16
  EPOCH: 5
  LR: 0.0003
  LR_DROP_EPOCH: 4
  GRAD_CLIP_NORM: 0.1
  NUM_WORKER: 1
  PRINT_INTERVAL: 32
  VAL_EPOCH_INTERVAL: 1
  WEIGHT_DECAY: 0.0001
  SEED: 42
  CHECKPOINT_INTERVAL: 256
  MASKING:
    OPERATOR: cox
    RATIO: 0.3
  ORR:
    ENABLED: True
    GAMMA: 0.0002
  AFKD:
    KD: 0.05
    TAU0: 10.0
    RHO: 10.0
    STUDENT_INIT: teacher
TEST:
  SEARCH_SIZE: 128
  TEMPLATE_SIZE: 64
