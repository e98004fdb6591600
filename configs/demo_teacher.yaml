# Teacher of the bundled demo model (models/demo/, issue 9): the ORTrack architecture
# reduced to train from scratch on this 2-core CPU, on `ortrack synth` scenes of seed 1000
# (never the bench preset's 20250611 nor the demo sequence's 77). Exact commands (see
# models/demo/MODEL_CARD.md for times and scores):
#   ortrack synth --layout got10k --sequences 320 --frames 100 --occlusion mixed \
#     --motion-blur --seed 1000 --out synth-train
#   ortrack train --config configs/demo_teacher.yaml --data GOT10K=synth-train --output teacher
# 64 x 64 template (factor 2), 128 x 128 search (factor 4): 4 x 4 and 8 x 8 tokens;
# 4 blocks of width 128 with 2 heads (head width 64 as in DeiT-tiny), head 64 channels;
# ORR with the Cox masking operator m_C at sigma 0.3.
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
  EPOCH: 38
  LR: 0.0005
  LR_DROP_EPOCH: 34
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
