"""yade-batch script of the true-triaxial test: reads this job's table row, runs it with the lab.

    bin/yade-lab-batch scripts/true-triaxial-sweep.table scripts/true_triaxial.py   # YADE's yade-batch
    bin/yade-lab batch scripts/true-triaxial-sweep.table --out results/true-triaxial  # the lab's own runner
"""
import os

from yade_lab.batch_table import spec_for_batch_job
from yade_lab.runner import run_spec

spec = spec_for_batch_job("true-triaxial", quick=os.environ.get("QUICK") == "1")
out = os.environ.get("YADE_LAB_OUT", "results/true-triaxial-batch")
result = run_spec(spec, out, log=print)
print("completed", result.path, result.summary)
