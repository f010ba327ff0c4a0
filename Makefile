VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test install clean docs-figures

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[rl,dev,fast,video,ray]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	SDL_VIDEODRIVER=dummy $(VENV)/bin/omni-nav demo --out out

test: $(STAMP)
	SDL_VIDEODRIVER=dummy MPLBACKEND=Agg $(PY) -m pytest

# rerun every job whose figures the docs quote and rewrite their blocks (a few minutes)
docs-figures: $(STAMP)
	SDL_VIDEODRIVER=dummy MPLBACKEND=Agg $(VENV)/bin/omni-nav docs-figures --write --all

clean:
	rm -rf $(VENV) out
