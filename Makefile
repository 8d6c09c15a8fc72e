# SEA force-control stack. Every target that runs code first runs `setup`
# (idempotent, stamp-based: a no-change `make setup` takes about a second).
.PHONY: setup demo test table3 stress readings figures bench interaction bench-ros bench-can bench-recording bench-discovery bench-writer-history bench-parameters chaos starvation sweep frequency dob-forms tuning sysid report clean distclean

setup:
	scripts/setup_env.sh

demo: setup
	scripts/run.sh python -m sea_sim.paper.demo

test: setup
	scripts/run.sh python -m pytest -q -n 2 --dist worksteal

table3: setup
	scripts/run.sh python -m sea_sim.paper.table3

# Table III's rows on the stress plants (config/stress_plants.yaml): results/stress.json
stress: setup
	scripts/run.sh python -m sea_sim.paper.table3 --stress

# Every open reading of the paper scored on Table III (docs/reproduction.md): results/readings.json
readings: setup
	scripts/run.sh python -m sea_sim.paper.readings

# Fig. 5/6-style figures of each scenario, whole run and zoomed: results/fig5_6/*.png
figures: setup
	scripts/run.sh python -m sea_sim.paper.readings_figures

bench: setup
	scripts/run.sh python -m sea_sim.bench.speed

# In-process interaction figures (setpoints, impedance, transparency): results/interaction.json
interaction: setup
	scripts/run.sh python -m sea_sim.bench.interaction

bench-ros: setup
	scripts/run.sh python -m sea_sim.bench.ros_graph --actuators 1,2,4

# What a run-time change holds up the controller's executor: results/parameter_stall.json
bench-parameters: setup
	scripts/run.sh python -m sea_sim.bench.parameter_stall

# how soon a node joining the running graph is matched, Fast DDS's defaults vs the
# shipped discovery profile (docs/real-time.md, "Discovery"): results/discovery.json
bench-discovery: setup
	scripts/run.sh python -m sea_sim.bench.discovery

# What a stalled reliable reader still receives per writer depth: results/writer_history.json
bench-writer-history: setup
	scripts/run.sh python -m sea_sim.bench.writer_history

bench-can: setup
	scripts/run.sh python -m sea_sim.bench.can_bus

bench-recording: setup
	scripts/run.sh python -m sea_sim.bench.recording

# Fault injection, real time, the robot layout (docs/safety.md; not the opt-in clock_jump): results/chaos.json
chaos: setup
	scripts/run.sh python -m sea_sim.bench.chaos --rt

# A starved controller, in-process, under the shipped safety values: results/starvation.json
starvation: setup
	scripts/run.sh python -m sea_sim.bench.starvation

# Beyond the paper: robustness sweep, frequency analysis, automatic tuning.
sweep: setup
	scripts/run.sh python -m sea_sim.analysis.sweep

frequency: setup
	scripts/run.sh python -m sea_sim.analysis.frequency

# The DOB's discretisations side by side (docs/robust-loops.md): results/dob_forms.json
dob-forms: setup
	scripts/run.sh python -m sea_sim.analysis.dob_forms

tuning: setup
	scripts/run.sh python -m sea_sim.analysis.tuning

# Identification on the simulator, perturbed plant (docs/identification.md): results/sysid.json
sysid: setup
	scripts/run.sh python -m sea_sim.bench.sysid

# One page per results/*.json under docs/results/, with the run's date and host (docs/results/README.md)
report: setup
	scripts/run.sh python -m sea_sim.bench.report

# Build outputs and caches (keeps .venv and results/).
clean:
	rm -rf ros2_ws/build ros2_ws/install ros2_ws/log .pytest_cache .hypothesis
	find . -path ./.venv -prune -o -path ./.git -prune -o -type d -name __pycache__ -print0 | xargs -0 rm -rf

# clean + the venv (next `make setup` reinstalls everything, ~1 min).
distclean: clean
	rm -rf .venv
