"""System identification of a SEA from a recording: the two-mass model of eq. (1)-(5).

Modules, one job each:

``excitation``  the excitation signals (multisine, PRBS, chirp on the motor torque),
                read from ``config/scenarios/excitation_*.yaml`` and checked with the
                schema's rules (``sea_control.params.check_value``)
``model``       the grey-box model: the five free parameters of ``PlantParams``
                (J_m, B_m, K, J_l, B_l; N known) -> P_n of eq. (3), simulated with
                a zero-order hold, exactly as the plant holds a motor torque
``data``        an identification record (applied motor torque, deflection) from an
                MCAP recording
``fit``         frequency-response estimate, its coefficient fit as the first guess,
                the output-error fit (scipy.optimize.least_squares), confidence
                intervals and fit %
``cli``         console script ``sysid RECORDING``: the fit, a Bode PNG, and a
                parameter YAML to layer on ``config/sea.yaml`` with ``--params-file``
``excite``      console script ``sysid_excite``: the excitation open loop through
                the CAN driver core (its arming, watchdog and envelope), recorded
                as MCAP; its loop also runs the simulator's lockstep experiment

Robot side: nothing here needs the simulator (a module can identify itself).
The simulated end-to-end experiment is ``sea_sim.bench.sysid`` (``make sysid``).
"""
