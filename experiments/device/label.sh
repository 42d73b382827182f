# Issue 29 on the GPU host: first-decision labels of many training arrangements of eval's
# moderate objects (experiments/grasp_headroom.py --bank): LABEL_COUNT arrangements (default
# 256) of TrainConfig seed LABEL_SEED (16) settled on every core into /tmp/label_s$SEED/bank
# (kept on a warm machine: a later call reads them back), then LABEL_ROUNDS (2) start views
# each with every valid candidate executed on `c` on every thread. LABEL_S bounds it. Copy the
# record to results and fit on it with critic_fit.py --more-headroom.
source experiments/device/setup.sh
seed=${LABEL_SEED:-16}; out=/tmp/label_s$seed
timeout ${LABEL_S:-560} python experiments/grasp_headroom.py --levels moderate \
  --rounds ${LABEL_ROUNDS:-2} --bank $seed ${LABEL_COUNT:-256} ${LABEL_ARGS:-} --out $out \
  2>&1 | grep -v "grasps  *grasp_headroom.py" | tee $OUT/label_s$seed.log
for f in $out/grasp_headroom.json $out/grasp_headroom.md; do [ -f $f ] && cp $f $OUT/; done
[ -d $out/bank/cases ] && tar czf $OUT/bank_cases_s$seed.tar.gz -C $out/bank cases
