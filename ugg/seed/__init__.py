"""The seed optimizer (round 0, DESIGN §7): DexGraspNet's energy minimised on the project's hand."""
