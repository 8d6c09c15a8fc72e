# A force setpoint from an application, sent at its own rate (1 Hz to 1 kHz),
# asynchronous to the 1 kHz loop (SI units). The controller takes it with
# reference_source: setpoint on ~/setpoint; its age is judged by when it arrived.
std_msgs/Header header         # when the application made it (informative)
float64 spring_torque          # desired spring torque [N m]
