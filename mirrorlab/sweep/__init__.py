"""Design loop: figures of merit of a rig, sweeps over design and rig parameters on Dask, optimisation with Optuna."""
