P=.venv/bin/python
for args in "--mode lockstep --seconds 0.5" "--mode realtime --seconds 2" "--mode realtime --seconds 2 --kernel-sync" "--mode lockstep --seconds 0.5 --root /work/main" "--mode realtime --seconds 2 --root /work/main"; do
  echo "ARGS $args"; $P tools/bench/syscalls.py $args 2>&1 | tail -2
done
