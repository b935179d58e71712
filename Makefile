# The README's two commands: `make report` (the main job) and `make test`.
# Both create the project's own virtual environment in .venv when it is missing.
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: report report-quick test test-slow bench install clean

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --upgrade pip
	# torch first and pinned: any other version pulls a multi-GB CUDA build.
	$(PY) -m pip install "torch==2.13.0"
	$(PY) -m pip install -e ".[train,test,video,distributed]"
	touch $(STAMP)

install: $(STAMP)

report: $(STAMP)
	MUJOCO_GL=egl $(VENV)/bin/cerg-gym report --out reports

report-quick: $(STAMP)
	MUJOCO_GL=egl $(VENV)/bin/cerg-gym report --quick --out reports

test: $(STAMP)
	MUJOCO_GL=egl $(PY) -m pytest -q

# the long checks kept out of `make test` (marked `slow`); CI runs both
test-slow: $(STAMP)
	MUJOCO_GL=egl $(PY) -m pytest -q -m slow

bench: $(STAMP)
	MUJOCO_GL=egl $(VENV)/bin/cerg-gym bench

clean:
	rm -rf $(VENV)
