# yade-lab: make targets (see README.md). Everything runs on Debian's /usr/bin/python3 (YADE's bindings).
PY      := /usr/bin/python3
LAB     := bin/yade-lab
OUT     ?= results/$(EXP)
SEED    ?= 1
JOBS    ?=
QUICKFLAG := $(if $(filter 1 yes true,$(QUICK)),--quick,)
JOBSFLAG  := $(if $(JOBS),--jobs $(JOBS),)
MATFLAG   := $(if $(MATERIAL),--material $(MATERIAL),)
SETFLAG   := $(if $(SET),--set "$(SET)",)
export PYTHONPATH := $(CURDIR)

.PHONY: setup demo test test-fast run post bench clay-triaxial rockfill-shear help

help:
	@echo "make setup | demo | test | bench | clay-triaxial [QUICK=1] | run EXP=... OUT=... | post FILES=... OUT=..."

setup:
	bash .ci/setup.sh

demo:
	$(LAB) run clay-triaxial --out results/demo/clay-triaxial --seed $(SEED) $(JOBSFLAG)

test:
	$(PY) -m pytest -q tests

test-fast:
	$(PY) -m pytest -q -m "not yade" tests

run:
	@test -n "$(EXP)" || (echo "make run: give EXP=<experiment>" >&2; exit 2)
	$(LAB) run $(EXP) --out $(OUT) --seed $(SEED) $(MATFLAG) $(SETFLAG) $(QUICKFLAG) $(JOBSFLAG)

post:
	@test -n "$(FILES)" || (echo "make post: give FILES='a.csv b.csv'" >&2; exit 2)
	$(LAB) post $(FILES) --out $(if $(filter results/,$(OUT)),results/post,$(OUT))

clay-triaxial:
	$(LAB) run clay-triaxial --out $(if $(filter results/,$(OUT)),results/clay-triaxial$(if $(QUICKFLAG),-quick,),$(OUT)) --seed $(SEED) $(MATFLAG) $(SETFLAG) $(QUICKFLAG) $(JOBSFLAG)

rockfill-shear:
	$(LAB) run rockfill-shear --out $(if $(filter results/,$(OUT)),results/rockfill-shear$(if $(QUICKFLAG),-quick,),$(OUT)) --seed $(SEED) $(MATFLAG) $(SETFLAG) $(QUICKFLAG) $(JOBSFLAG)

bench:
	$(LAB) bench --out results/bench $(QUICKFLAG) $(if $(WHICH),--which $(WHICH),)

# calibration and sensitivity (docs/calibration.md): CASE=<case.yaml> OUT=<dir> [METHOD=oat|morris] [BUDGET=n]
.PHONY: calibrate sensitivity
calibrate:
	@test -n "$(CASE)" || (echo "make calibrate: give CASE=<case.yaml> OUT=<dir>" >&2; exit 2)
	$(LAB) calibrate $(CASE) --out $(if $(filter results/,$(OUT)),results/calibration/$(basename $(notdir $(CASE))),$(OUT)) $(JOBSFLAG) $(if $(BUDGET),--budget $(BUDGET),)

sensitivity:
	@test -n "$(CASE)" || (echo "make sensitivity: give CASE=<case.yaml> OUT=<dir> [METHOD=oat|morris]" >&2; exit 2)
	$(LAB) sensitivity $(CASE) --out $(if $(filter results/,$(OUT)),results/sensitivity/$(basename $(notdir $(CASE))),$(OUT)) $(JOBSFLAG) $(if $(METHOD),--method $(METHOD),)

# rockfill sensitivity (seed 000 Figs. 9-11): three yade-batch tables at 75 kPa, then curves and a table
.PHONY: rockfill-sensitivity
RFS_OUT := $(if $(filter results/,$(OUT)),results/rockfill-sensitivity$(if $(QUICKFLAG),-quick,),$(OUT))
rockfill-sensitivity:
	$(LAB) batch scripts/rockfill_sensitivity_friction.table --out $(RFS_OUT)/friction $(QUICKFLAG) $(JOBSFLAG)
	$(LAB) batch scripts/rockfill_sensitivity_stiffness.table --out $(RFS_OUT)/stiffness $(QUICKFLAG) $(JOBSFLAG)
	$(LAB) batch scripts/rockfill_sensitivity_rolling.table --out $(RFS_OUT)/rolling $(QUICKFLAG) $(JOBSFLAG)
	PYTHONPATH=. /usr/bin/python3 scripts/rockfill_sensitivity_report.py $(RFS_OUT)

# headless regression against results/baselines/ (docs/regression.md): [FULL=1] [ONLY='clay-triaxial ...'] [JOBS=n]
.PHONY: regression regression-update
REGFLAGS = $(if $(filter 1 yes true,$(FULL)),--full,) $(if $(ONLY),--only $(ONLY),) $(if $(SEEDS),--seeds $(SEEDS),)
REGJOBS = $(if $(JOBS),YADE_LAB_JOBS=$(JOBS),)
regression:
	$(REGJOBS) YADE_LAB_MAKE_COMMAND='make regression$(if $(FULL), FULL=$(FULL),)' $(PY) scripts/regression.py $(REGFLAGS)

regression-update:
	@test -n "$(REASON)" || (echo 'make regression-update: give REASON="why the baselines change"' >&2; exit 2)
	$(REGJOBS) YADE_LAB_MAKE_COMMAND='make regression-update$(if $(FULL), FULL=$(FULL),) REASON=...' $(PY) scripts/regression.py --update --reason "$(REASON)" $(REGFLAGS)

# discrepancy workflow (docs/diagnosis.md): CASE=<case.yaml> OUT=<dir>
.PHONY: diagnose discrepancy-demo
diagnose:
	@test -n "$(CASE)" || (echo "make diagnose: give CASE=<case.yaml> OUT=<dir>" >&2; exit 2)
	$(LAB) diagnose $(CASE) --out $(if $(filter results/,$(OUT)),results/diagnosis/$(basename $(notdir $(CASE))),$(OUT)) $(JOBSFLAG)

discrepancy-demo:
	$(PY) -m yade_lab.diagnosis.demo --out $(if $(filter results/,$(OUT)),results/discrepancy-demo,$(OUT)) $(if $(filter 1 yes true,$(REGENERATE)),--regenerate,)

reliability:
	$(PY) -m yade_lab.reliability $(if $(filter rockfill-shear,$(ONLY)),--only rockfill-shear,)

# the hidden-effect proofs of the discrepancy workflow on YADE (tests/test_diagnosis_yade.py, ~7 min each on
# one core; not part of make test): hidden bonds -> bond_cohesion, hidden rolling resistance ->
# rolling_resistance, control -> null
.PHONY: diagnosis-proof
diagnosis-proof:
	YADE_LAB_DIAGNOSIS_PROOF=1 $(PY) -m pytest -q -s tests/test_diagnosis_yade.py $(if $(ONLY),-k "$(ONLY)",)

# sand direct shear (seed 001, docs/sand.md)
.PHONY: sand-shear sand-coarse-graining sand-sensitivity sand-micro sand-bench
sand-shear:
	$(LAB) run sand-shear --out $(if $(filter results/,$(OUT)),results/sand-shear$(if $(QUICKFLAG),-quick,),$(OUT)) --seed $(SEED) $(MATFLAG) $(SETFLAG) $(QUICKFLAG) $(JOBSFLAG)

SCG_OUT := $(if $(filter results/,$(OUT)),results/sand-coarse-graining,$(OUT))
sand-coarse-graining:
	$(PY) scripts/sand_coarse_graining.py --out $(SCG_OUT) $(if $(SCALES),--scales $(SCALES),) $(if $(SEEDS),--seeds $(SEEDS),) $(if $(PRESSURES),--pressures $(PRESSURES),) $(if $(INERTIAL),--inertial-number $(INERTIAL),) $(if $(THREADS),--threads-per-job $(THREADS),) $(JOBSFLAG)

SSS_OUT := $(if $(filter results/,$(OUT)),results/sand-sensitivity$(if $(QUICKFLAG),-quick,),$(OUT))
sand-sensitivity:
	$(LAB) batch scripts/sand_sensitivity_friction.table --out $(SSS_OUT)/friction $(QUICKFLAG) $(JOBSFLAG)
	$(LAB) batch scripts/sand_sensitivity_rolling.table --out $(SSS_OUT)/rolling $(QUICKFLAG) $(JOBSFLAG)
	$(LAB) batch scripts/sand_sensitivity_damping.table --out $(SSS_OUT)/damping $(QUICKFLAG) $(JOBSFLAG)
	$(PY) scripts/sand_sensitivity_report.py $(SSS_OUT)

sand-micro:
	$(LAB) run sand-shear --out $(if $(filter results/,$(OUT)),results/sand-micro$(if $(QUICKFLAG),-quick,),$(OUT)) --seed $(SEED) --set "normal_stress_kpa=160 snapshots=true $(SET)" $(MATFLAG) $(QUICKFLAG)

sand-bench:
	$(PY) scripts/sand_bench.py --out $(if $(filter results/,$(OUT)),results/bench,$(OUT)) $(if $(SCALES),--scales $(SCALES),) $(if $(THREADS),--threads $(THREADS),)

# true-triaxial (seed 002, docs/true-triaxial.md): the 30-test p x b sweep as a yade-batch table; QUICK=1 a small
# cell at 2.4 MPa with b = 0 and 1 (about a minute)
.PHONY: true-triaxial
TT_OUT = $(if $(filter results/,$(OUT)),results/true-triaxial$(if $(QUICKFLAG),-quick,),$(OUT))
true-triaxial:
ifeq ($(QUICKFLAG),)
	$(LAB) batch scripts/true-triaxial-sweep.table --out $(TT_OUT) $(JOBSFLAG)
else
	$(LAB) run true-triaxial --out $(TT_OUT) --seed $(SEED) $(MATFLAG) $(SETFLAG) --quick $(JOBSFLAG)
endif
