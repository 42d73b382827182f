# Issue 29 on the GPU host: a training run on the c backend (every host core) with the SAC
# updates on the GPU, in /tmp/trgpu on the machine, continued with --resume by the next call on
# the warm machine. TRAIN_S bounds the call, TRAIN_LIMIT the seconds of iterations (set-up and
# compilation come before), TRAIN_ENVS / TRAIN_SCENES / TRAIN_SEED the run (fixed over a chain).
# A carried .trbank/scenes (the bank settled on another machine: train.bank_scenes of the same
# seed, scenes and objects) saves the first call the settling (4.5 min on 16 cores).
# TRAIN_SLEEP (default: island sleeping on c at 0.1, 2.1x the awake grasp rate at 30 objects on
# an H200 host with outcomes equal on 0.976, experiments/README) is the run's physics; set it
# to "" for the awake physics of the earlier chains. TRAIN_EXTRA adds flags (e.g. "--object-set
# severe": new arrangements of the severe cases' objects).
source experiments/device/setup.sh
R=/tmp/trgpu; RESUME=""; [ -f $R/checkpoint.msgpack ] && RESUME="--resume"
# A fresh machine continues the chain from its last agent, committed (agent.msgpack of $OUT,
# 3.4 KB) in experiments/results/train_chain/ after every session that trained, or TRAIN_AGENT;
# on a fresh replay (the same seed: the carried bank).
A=${TRAIN_AGENT:-experiments/results/train_chain/agent.msgpack}
[ -z "$RESUME" ] && [ -f $A ] && RESUME="--init-agent $A"
[ -d .trbank/scenes ] && [ ! -d $R/scenes ] && mkdir -p $R && cp -r .trbank/scenes $R/
timeout ${TRAIN_S:-585} python -m apeg_mjx.train --num-envs ${TRAIN_ENVS:-128} --objects 30 \
  --clutter severe --scenes ${TRAIN_SCENES:-96} --eval-scenes 1 --iterations 1000 \
  --updates-per-iteration 64 --batch-size 256 --replay-capacity 16384 --warmup-iterations 0 \
  --checkpoint-every 2 --eval-rounds 0 --impl c --all-candidates --cloud-radius 0.1 \
  --grasp-geometry --shape-features --no-encoder --feature-path 10 --seed ${TRAIN_SEED:-11} \
  --time-limit ${TRAIN_LIMIT:-360} ${TRAIN_SLEEP---sleep --sleep-tolerance 0.1} ${TRAIN_EXTRA:-} $RESUME --out $R 2>&1 | tee -a /tmp/train.log
for f in metrics.jsonl config.json policy.msgpack agent.msgpack learning_curve.png; do
  [ -f $R/$f ] && cp $R/$f $OUT/; done; cp /tmp/train.log $OUT/train_gpu.log; ls -la $R
