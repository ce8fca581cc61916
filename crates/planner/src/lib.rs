//! `sightline-planner`: the GPMP2-style receding-horizon trajectory optimiser for the holonomic base.
