# Third stage of the bundled demo model's teacher (issue 9): the run of
# demo_teacher_finetune.yaml (60 epochs) continued in the same run directory with --resume
# for epochs 61-74 on twice the data (lr 3e-4, dropped 10x after epoch 71). The data is
# the 320 sequences of seed 1000 plus 640 new sequences of seed 2000, in one GOT-10k
# folder of links (the sampler draws sequences uniformly, so 960 sequences in one folder
# weigh every sequence alike):
#   ortrack synth --layout got10k --sequences 640 --frames 100 --occlusion mixed \
#     --motion-blur --seed 2000 --out synth-train2
#   mkdir -p combined/train && cd combined/train
#   for d in ../../synth-train/train/synth_*; do ln -s $d a_$(basename $d); done
#   for d in ../../synth-train2/train/synth_*; do ln -s $d b_$(basename $d); done
#   ls | grep _synth > list.txt && cd ../..
#   ortrack train --config configs/demo_teacher_stage3.yaml --data GOT10K=combined \
#     --output teacher --resume
# (resume restores the weights, AdamW moments and data position of epoch 60's end).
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
  EPOCH: 74
  LR: 0.0003
  LR_DROP_EPOCH: 71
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
