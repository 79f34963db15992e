# The two entry points: `make demo` (set up, run the quickstart scenario) and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test bench sweeps tradeoff compare docs mutate clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/swarm run configs/quickstart.toml

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python bench/policy_scaling.py

# Mutation testing of the core (docs/testing.md): two workers, niced, results kept in mutants/ (re-runs test only
# what changed). MUTANTS='mavwire.codec* link.loss*' restricts it to some modules' mutants (and re-tests them).
MUTANTS ?=
MUTATE_JOBS ?= 2
mutate: $(STAMP)
	$(BIN)/pip install --quiet -e '.[test,mutate]'
	nice -n 15 $(BIN)/mutmut run --max-children $(MUTATE_JOBS) $(foreach m,$(MUTANTS),'$(m)')
	$(BIN)/python tests/mutation_summary.py

# Regenerate every figure of docs/results.md (takes a while on 2 cores). FRESH= (empty) resumes instead: a sweep
# stopped part way (killed, Ctrl-C) runs only what its folder lacks (docs/cluster.md, "Resuming"); CLUSTER=ADDRESS
# sends the runs to a Dask scheduler.
FRESH ?= --fresh
CLUSTER ?=
CLUSTER_FLAG := $(if $(CLUSTER),--cluster $(CLUSTER))
sweeps: $(STAMP)
	for f in configs/paper/*.toml; do $(BIN)/swarm sweep $$f --out results/sweeps/$$(basename $$f .toml) $(FRESH) $(CLUSTER_FLAG) --quiet || exit 1; done

# Issue 7 (docs/results.md, "Beyond the paper"): the trade-off fronts and the ablation (tradeoff), and the
# comparisons at equal measured power on every point of Figs. 2-4 of both feasible families, the open-loop-unstable
# one (fig*_unstable) and the stable one (fig*_feasible) (compare); one job each (JOBS=2: two).
RIVALS := semantic,csi_lqr,paper,periodic_pid,triggered_pid,triggered_lqr
JOBS ?= 1
tradeoff: $(STAMP)
	for f in configs/tradeoff/*.toml configs/ablation/*.toml; do \
	  $(BIN)/swarm sweep $$f --jobs $(JOBS) --out results/$$(basename $$(dirname $$f))/$$(basename $$f .toml) $(FRESH) $(CLUSTER_FLAG) --quiet || exit 1; done

compare: $(STAMP)
	for f in fig2_unstable fig3_unstable fig4_unstable fig2_feasible fig3_feasible fig4_feasible; do \
	  $(BIN)/swarm compare configs/paper/$$f.toml --reference semantic_riccati \
	  --rivals $(RIVALS) --slots 4000 --jobs $(JOBS) --out results/compare/$$f $(CLUSTER_FLAG) --quiet || exit 1; done

# Regenerate the key table of docs/scenarios.md from the schema (everything after "## Keys").
docs: $(STAMP)
	sed -n '1,/^## Keys$$/p' docs/scenarios.md > docs/scenarios.md.tmp
	echo >> docs/scenarios.md.tmp
	$(BIN)/swarm schema >> docs/scenarios.md.tmp
	mv docs/scenarios.md.tmp docs/scenarios.md

clean:
	rm -rf $(VENV) results .pytest_cache mutants
