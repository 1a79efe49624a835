P=.venv/bin/python
$P tools/bench/vcan.py --seconds 5 2>&1 | grep -v "^BENCH_VCAN_JSON" ; 
echo "MAIN lockstep"; $P tools/bench/syscalls.py --mode lockstep --seconds 0.5 --root /work/main 2>&1 | tail -1
echo "MAIN realtime"; $P tools/bench/syscalls.py --mode realtime --seconds 2 --root /work/main 2>&1 | tail -1
