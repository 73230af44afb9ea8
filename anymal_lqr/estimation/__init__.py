"""State estimation (issue 17): the base pose and twist from the IMU, the joint encoders and the feet in
contact, as the paper's framework takes them (Sec. II.A: the CoM state "given by the state estimator
which also runs at 400 Hz").

``measurements``
    ``ImuReading``, ``JointReading``: what the sensors report (the emulator's sensor model makes them).
``kalman``
    ``LinearKalmanFilter``: the predict/update equations, generic (tested against batch least squares).
``state_estimator``
    ``StateEstimator``: the contact-aided linear Kalman filter of a legged robot (base position and
    velocity and the four foot positions, orientation from the IMU), input validation and the
    hold-last-good policy.
``accuracy``
    ``AccuracyMeter``: the estimate against the emulator's ground truth over a run.
"""
