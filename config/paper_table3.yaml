# Table III of the paper: RMS force-tracking error [N m]. Reference values only.
paper_table3:
  "1":   {mpc: 1.5567, mpc_dob: 1.4626, ff_pid_dob: 1.6509}
  "2":   {mpc: 1.5630, mpc_dob: 1.4111, ff_pid_dob: 1.5954}
  "3":   {mpc: 0.2894, mpc_dob: 0.1037, ff_pid_dob: 0.4728}
  "4":   {mpc: 0.7209, mpc_dob: 0.0607, ff_pid_dob: 0.4361}
  "5.1": {mpc: 1.5514, mpc_dob: 1.4618, ff_pid_dob: 1.6507}
  "5.2": {mpc: 1.6432, mpc_dob: 1.5519, ff_pid_dob: 1.7304}
  "5.3": {mpc: 1.4379, mpc_dob: 1.4568, ff_pid_dob: 1.5709}
  "6.1": {mpc: 2.4333, mpc_dob: 1.5871, ff_pid_dob: 1.7694}
  "6.2": {mpc: 2.6049, mpc_dob: 1.3810, ff_pid_dob: 1.5690}
