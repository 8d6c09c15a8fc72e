# Desired spring torque (force reference) for sample k (SI units).
std_msgs/Header header
uint64 seq                     # sample index k
float64 spring_torque          # desired spring torque [Nm]
float64 deflection             # desired spring deflection theta_d [rad] (= spring_torque / K)
