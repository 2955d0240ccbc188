# Where data and runs live. Override on the command line, e.g. paths.data_dir=/datasets/gc_shards
root_dir: ${oc.env:GCRAFTER_ROOT,.}
data_dir: ${paths.root_dir}/data/shards
bench_dir: ${paths.root_dir}/data/benchmarks  # evaluation GT (python -m data_prep benchmark NAME --out BENCH)
output_root: ${paths.root_dir}/outputs
# The run directory; filled in by train.py from Hydra's run dir (hydra.run.dir=DIR places a run).
run_dir: null
