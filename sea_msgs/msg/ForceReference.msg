# Desired spring torque (force reference) for sample k (SI units).
std_msgs/Header header
uint64 seq                     # sample index k
uint32 run_id                  # run epoch it belongs to (0: any run, e.g. a standalone reference)
float64 spring_torque          # desired spring torque [Nm]: what the controller tracks
float64 deflection             # desired spring deflection theta_d [rad] (= spring_torque / K of
                               # the sender's model; informative: the controller divides by its own)
