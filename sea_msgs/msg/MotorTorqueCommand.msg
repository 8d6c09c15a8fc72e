# Motor torque command computed from the ActuatorState with the same seq (SI units).

# solver status (field `solver_status`)
uint8 SOLVER_NONE=0            # no optimiser used (e.g. PID mode)
uint8 SOLVER_OK=1              # QP solved
uint8 SOLVER_FALLBACK=2        # solver failed / timed out: fallback law used
uint8 SOLVER_STALE_STATE=3     # no fresh state: zero torque commanded
uint8 SOLVER_INVALID_INPUT=4   # non-finite reference or state: zero torque commanded

std_msgs/Header header
uint64 seq                     # = seq of the ActuatorState this command answers
uint32 run_id                  # = run_id of that ActuatorState
string controller_id           # identity of the writer (fully qualified node name + instance token); the plant or driver follows one
float64 motor_torque           # commanded motor torque [Nm] (after DOB compensation and saturation)
float64[<=32] planned_motor_torque  # [Nm] entry i: the torque planned for the period of state seq+1+i (MPC: its next moves with this compensation; empty: no plan, FF+PID); applied when those commands are late if safety.late_command is plan
float64 controller_output      # controller output u_c before DOB compensation [Nm]
float64 disturbance_compensation  # DOB compensation added to u_c [Nm]
string mode                    # controller mode, e.g. "pid", "mpc", "mpc_dob"
bool saturated                 # true if motor_torque was clipped to the torque limit
uint8 solver_status            # SOLVER_*
float64 solve_time_us          # controller computation time [us]
