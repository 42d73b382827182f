# Issue 31 on the GPU host, after warp.sh installed warp-lang on this warm machine: the env's warp
# tests on a CUDA device (isolated grasps, NaN isolation, no-slip, island sleeping with the trees
# awake logged: the cases the CPU skips), then train and the quick evaluation end to end on
# --impl warp. pytest is not in the image: a carried .pyt/pytest.tar.xz unpacks into /tmp/site;
# made here from a venv with the test extra: cd .venv/lib/python3.*/site-packages && tar cf -
# _pytest pytest py.py iniconfig pluggy xdist execnet packaging *pytest*.dist-info
# pluggy-*.dist-info iniconfig-*.dist-info execnet-*.dist-info packaging-*.dist-info | xz -6.
# The tests took more than 280 s on an H200 (session 42: 12 of 15 in 280 s), so the steps go in
# two calls: E2E_STEPS=tests, then E2E_STEPS=train and E2E_STEPS=eval (train's set-up and
# compile outlasted 170 s on an H200 in session 44; default: all three, over 600 s). Train runs
# 10-object scenes: its held-out comparison after the iterations is 4 methods x objects // 2
# cycles (at 20 objects, 40 cycles of about 20 s on warp, more than a call in session 46). On a
# fresh machine Warp's kernels compile first and the comparison outlasts the call (session 50):
# E2E_STEPS=train again on the warm machine resumes the run (--resume) and ends it. Warp's
# per-step solver warnings and module-load lines are left out of the log.
source experiments/device/setup.sh
[ -d /tmp/site/warp ] || { echo "warp-lang not installed on this machine: run warp.sh first"; exit 3; }
if [ -f .pyt/pytest.tar.xz ] && [ ! -d /tmp/site/_pytest ]; then
  python3 -c "import tarfile; tarfile.open('.pyt/pytest.tar.xz').extractall('/tmp/site')" || exit 5
fi
L=$OUT/warp_e2e.log; failed=""; steps=" ${E2E_STEPS:-tests train eval} "
if [[ $steps == *" tests "* ]]; then
  timeout ${E2E_TEST_S:-480} python -m pytest -n 0 -p no:cacheprovider -rA \
    tests/test_grasp_physics.py tests/test_robot_env.py -k "warp" 2>&1 | tee -a $L || failed+=" tests"
fi
if [[ $steps == *" train "* ]]; then
  resume=""; [ -f /tmp/trwarp/checkpoint.msgpack ] && resume=--resume  # an earlier call's run
  timeout ${E2E_TRAIN_S:-560} python -m apeg_mjx.train --impl warp --num-envs ${E2E_ENVS:-64} \
    --objects 10 --clutter moderate --scenes 16 --eval-scenes 2 --iterations 3 \
    --warmup-iterations 1 --eval-rounds 1 --time-limit 90 --out /tmp/trwarp $resume 2>&1 \
    | grep -v "iterations limit reached\|To disable the print\|load on device" | tee -a $L \
    || failed+=" train"
fi
if [[ $steps == *" eval "* ]]; then
  timeout ${E2E_EVAL_S:-200} python -m apeg_mjx.eval --quick --levels moderate --impl warp \
    --out /tmp/evwarp 2>&1 | tee -a $L || failed+=" eval"
fi
for f in /tmp/trwarp/metrics.jsonl /tmp/trwarp/config.json /tmp/evwarp/*.md /tmp/evwarp/*.csv; do
  [ -f $f ] && cp $f $OUT/; done
[ -z "$failed" ] || { echo "failed:$failed"; exit 1; }
