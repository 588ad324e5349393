"""The controller: Panda model (Pinocchio), the eq. 3.1 parameter transformation, the IMOGIC
law, torque laws, controllers and the 1 kHz loop."""
