source experiments/device/setup.sh
timeout ${EVAL_S:-580} python -m apeg_mjx.eval --out /tmp/evalrun --batch-episodes ${EVAL_BATCH:-450} \
  --time-limit ${EVAL_LIMIT:-470} 2>&1 | tee -a /tmp/eval.log
cp /tmp/eval.log $OUT/
for f in table1.md table2.md episodes.csv fig4_outcomes.png fig5_tsr_vs_occlusion.png timing.json; do
  [ -f /tmp/evalrun/$f ] && cp /tmp/evalrun/$f $OUT/; done; ls -la /tmp/evalrun
