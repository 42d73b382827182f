# Issue 26 on the GPU host: the fixed clutter grasps of experiments/grasp_steps.py on `c` and
# MJX-JAX (their outcome agreement, and MJX-JAX's own steps sweep), STEPS_ARGS replacing the
# default. Progress is kept in /tmp/steps.json after every chunk of grasps, so a later call on
# the warm machine continues where the last one stopped (STEPS_S bounds a call); each call
# returns the json, the log and the table so far. Copy them to results when the table is whole.
source experiments/device/setup.sh
timeout ${STEPS_S:-540} python experiments/grasp_steps.py \
  ${STEPS_ARGS:---impl c jax --settings 0.002:1 0.003:1 0.004:1 --per-case 10 --chunk 67} \
  --json /tmp/steps.json 2>&1 | tee -a /tmp/steps.log
[ -f /tmp/steps.json ] && cp /tmp/steps.json $OUT/grasp_steps.json
cp /tmp/steps.log $OUT/grasp_steps.log
