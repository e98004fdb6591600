# The bundled demo model (issue 9): a 3-block ORTrack student distilled with AFKD from the
# demo teacher after its third stage (epoch 74 of demo_teacher.yaml,
# demo_teacher_finetune.yaml and demo_teacher_stage3.yaml, one after the other in the
# same run directory), on the same 960 sequences as that stage. It starts from the
# teacher's first 3 blocks and its head. Exact command:
#   ortrack distill --teacher teacher/checkpoints/ep0074.safetensors \
#     --config configs/demo_student.yaml --data GOT10K=combined --output student
#   cp student/checkpoints/ep0008.safetensors models/demo/ortrack_demo.safetensors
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
  PRETRAIN_FILE: ""
  IS_DISTILL: True
  BACKBONE:
    TYPE: deit_tiny_patch16_224
    STRIDE: 16
    EMBED_DIM: 128
    DEPTH: 3
    NUM_HEADS: 2
  HEAD:
    TYPE: CENTER
    NUM_CHANNELS: 64
TRAIN:
  BACKBONE_MULTIPLIER: 1.0    # the reference's 0.1 protects ImageNet weights; ours start random
  DROP_PATH_RATE: 0.0         # a short run from scratch under-fits, it does not over-fit
  BATCH_SIZE: 16
  EPOCH: 8
  LR: 0.0003
  LR_DROP_EPOCH: 6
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
  AFKD:
    KD: 0.05                  # the paper's 2e-5 would make the term ~1e-5 of the loss at this size (see smoke_distill.yaml)
    TAU0: 10.0
    RHO: 10.0
    STUDENT_INIT: teacher     # first DEPTH blocks and the head of the teacher
TEST:
  SEARCH_SIZE: 128
  TEMPLATE_SIZE: 64
