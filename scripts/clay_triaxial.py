"""yade-batch script of the clay triaxial test: reads this job's table row, runs it with the lab.

    bin/yade-lab-batch scripts/clay-triaxial-ocr.table scripts/clay_triaxial.py   # YADE's yade-batch
    bin/yade-lab batch scripts/clay-triaxial-ocr.table --out results/clay-batch  # the lab's own runner
"""
import os

from yade_lab.batch_table import spec_for_batch_job
from yade_lab.runner import run_spec

spec = spec_for_batch_job("clay-triaxial", quick=os.environ.get("QUICK") == "1")
out = os.environ.get("YADE_LAB_OUT", "results/clay-triaxial-batch")
result = run_spec(spec, out, log=print)
print("completed", result.path, result.summary)
