# Each target bootstraps .venv and the colcon workspace on first use.
# Pass arguments with ARGS, e.g. `make test ARGS='-k layout'`.
ARGS ?=

run:
	bash scripts/run $(ARGS)

test:
	bash scripts/test $(ARGS)

bench:
	bash scripts/bench $(ARGS)

clean:
	rm -rf build install log .venv .bootstrap.lock

.PHONY: run test bench clean
