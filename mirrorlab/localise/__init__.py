"""Localisation of swarm robots by the compact rig (Jud et al. Sect. 4-5), measured on rendered datasets: the LED spiral, EKF tracking, laser dots through the inner rim."""
