"""The robot computer's side of the motor controller: serial protocol, link and simulated MCU."""
