# Disturbance observer (DOB) output for sample k (SI units).
std_msgs/Header header
uint64 seq                     # sample index k
float64 disturbance_torque     # d_hat [Nm], input-equivalent, motor side
bool valid                     # false while the observer is not (yet) valid
