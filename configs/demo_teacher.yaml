# Teacher of the planned demo model (issue 9): the ORTrack architecture reduced to train
# from scratch on a CPU, on `ortrack synth` scenes (seeds 1000+, never the bench's 20250611
# nor the demo sequence's 77). Status: not yet trained to a usable model. Measured on the
# shared 2-core machine (load 14-18): 0.5-0.7 pairs/s, i.e. the 4096 pairs below take ~2 h there;
# after 170 steps (1360 pairs, 35 min) training IoU was 0.09. An idle machine or a GPU
# (--device cuda) is needed to finish the schedule.
#   ortrack synth --layout got10k --sequences 96 --frames 150 --occlusion mixed \
#     --motion-blur --seed 1000 --out /work/demo-run/synth-train
#   ortrack train --config configs/demo_teacher.yaml \
#     --data GOT10K=/work/demo-run/synth-train --output /work/demo-run/teacher
# 64 x 64 template (factor 2), 128 x 128 search (factor 4): 4 x 4 and 8 x 8 tokens;
# 4 blocks of width 128 with 2 heads (head width 64 as in DeiT-tiny), head 64 channels.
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
    SAMPLE_PER_EPOCH: 512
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
  BATCH_SIZE: 8
  EPOCH: 8
  LR: 0.0005
  LR_DROP_EPOCH: 7
  GRAD_CLIP_NORM: 0.1
  NUM_WORKER: 1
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
TEST:
  SEARCH_SIZE: 128
  TEMPLATE_SIZE: 64
