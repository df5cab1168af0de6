"""yade-batch script of the sand direct shear test (seed 001): reads this job's table row, runs it with the lab.

    bin/yade-lab-batch scripts/sand_sensitivity_friction.table scripts/sand_shear.py   # YADE's yade-batch
    bin/yade-lab batch scripts/sand_sensitivity_friction.table --out results/sand-batch  # the lab's own runner
"""
import os

from yade_lab.batch_table import spec_for_batch_job
from yade_lab.runner import run_spec

spec = spec_for_batch_job("sand-shear", quick=os.environ.get("QUICK") == "1")
out = os.environ.get("YADE_LAB_OUT", "results/sand-shear-batch")
result = run_spec(spec, out, log=print)
print("completed", result.path, result.summary)
