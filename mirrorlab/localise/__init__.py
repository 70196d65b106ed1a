"""Localisation of swarm robots by the compact rig (Jud et al. Sect. 4-5): LED fixes, EKF tracking."""
