"""The vehicle model: the quadrotor of Eq. 4 with the airframe's drag and lags, the attitude
loops, the estimate's errors and gusts. Pure numerics on the core."""
