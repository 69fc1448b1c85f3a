Measured 2026-12-22 with `OMP_NUM_THREADS=1 .venv/bin/python bench/bench_convergence.py --target default --scenes short-funnel-r4.3-w0.20 short-mass-r4.3-w0.20 --stop-fraction 0.5` (every level with `--set output.figures=false --set discharge.stop_fraction=0.5`): three-level mesh studies (cells x 2 per level) whose finest level is the resolution named. Wall times are those of the runs that made the levels (a level reused from an earlier run of the benchmark keeps its own); the machine below is the one of this run.

Machine:

- CPU: AMD EPYC, 2 CPUs available (`nproc`), 23.5 GiB memory
- lscpu: Hypervisor vendor KVM, Thread(s) per core 1, L2 cache 1 MiB (2 instances), L3 cache 32 MiB (1 instance)
- OS: Linux 6.18.44-fc-v5701 x86_64
- CPython 3.11.7, NumPy 2.4.6, SciPy 1.17.1, FiPy 4.0.3, gmsh 4.15.2
- fipyseg 0.1.0, git 4395798 (uncommitted changes in Makefile, bench/README.md, bench/run_all.py, docs/howto.rst, docs/performance.md, docs/scene_reference.rst, docs/theory.rst, docs/verification.rst, fipyseg/cli.py, fipyseg/verification/gray_thornton.py, tests/conftest.py, tests/physics/test_extremes.py, tests/physics/test_level_set.py, tests/test_discharge_scene.py)
- FiPy solver suite: `scipy` (species solver: `?`)
- BLAS: NumPy uses scipy-openblas 0.3.31.188.0 (OpenBLAS 0.3.31.188.0  USE64BITINT DYNAMIC_ARCH NO_AFFINITY Haswell MAX_THREADS=64); SciPy uses scipy-openblas 0.3.30 (OpenBLAS 0.3.30 DYNAMIC_ARCH NO_AFFINITY Haswell MAX_THREADS=64)
- `OMP_NUM_THREADS=1`, `OPENBLAS_NUM_THREADS=unset`
- load average (1, 5, 15 min) at the start 1.96, 2.88, 3.23, at the end 1.96, 2.86, 3.22

| scene | resolution | cells | wall (s) | largest GCI to 90 % | samples without a GCI | overall order | cost exponent p | unconverged flow updates | GCI <= 0.05 | finest <= 15 min |
|---|---|---|---|---:|---:|---:|---:|---|---|---|
| `short-funnel-r4.3-w0.20` | default | 992 / 1969 / 3853 | 7 / 19 / 73 | 0.491 | 2 of 9 | 0.40 | 1.70 ± 0.19 | 108 / 200 / 245 | no | yes |
| `short-mass-r4.3-w0.20` | default | 1489 / 2930 / 5782 | 8 / 41 / 112 | - | 9 of 9 | none (divergent: the finer pair differs more (R = 1.8)) | 1.97 ± 0.27 | 105 / 159 / 222 | no | yes |

Per outlet sample (finest level):

| scene | resolution | sample | mass discharged | normalised fines | order | GCI | band |
|---|---|---:|---:|---:|---:|---:|---:|
| `short-funnel-r4.3-w0.20` | default | 1 | 0.028 | 1.361 | 3.273 | 0.005229 | 0.007117 |
| `short-funnel-r4.3-w0.20` | default | 2 | 0.083 | 1.108 | 1.232 | 0.04947 | 0.05482 |
| `short-funnel-r4.3-w0.20` | default | 3 | 0.139 | 1.046 | 0.1995 | 0.4906 | 0.5131 |
| `short-funnel-r4.3-w0.20` | default | 4 | 0.194 | 1.042 |  |  |  |
| `short-funnel-r4.3-w0.20` | default | 5 | 0.250 | 1.064 | 9.954 | 2.755e-05 | 2.931e-05 |
| `short-funnel-r4.3-w0.20` | default | 6 | 0.306 | 0.826 |  |  |  |
| `short-funnel-r4.3-w0.20` | default | 7 | 0.361 | 0.816 | 0.3392 | 0.09524 | 0.07771 |
| `short-funnel-r4.3-w0.20` | default | 8 | 0.417 | 0.780 | 0.5282 | 0.1417 | 0.1106 |
| `short-funnel-r4.3-w0.20` | default | 9 | 0.472 | 0.718 | 5.719 | 0.00119 | 0.0008538 |
| `short-mass-r4.3-w0.20` | default | 1 | 0.028 | 1.297 |  |  |  |
| `short-mass-r4.3-w0.20` | default | 2 | 0.083 | 1.217 |  |  |  |
| `short-mass-r4.3-w0.20` | default | 3 | 0.139 | 1.176 |  |  |  |
| `short-mass-r4.3-w0.20` | default | 4 | 0.194 | 1.165 |  |  |  |
| `short-mass-r4.3-w0.20` | default | 5 | 0.250 | 1.151 |  |  |  |
| `short-mass-r4.3-w0.20` | default | 6 | 0.306 | 1.135 |  |  |  |
| `short-mass-r4.3-w0.20` | default | 7 | 0.361 | 1.119 |  |  |  |
| `short-mass-r4.3-w0.20` | default | 8 | 0.417 | 1.105 |  |  |  |
| `short-mass-r4.3-w0.20` | default | 9 | 0.472 | 1.094 |  |  |  |
