"""The machine and its world: what a scenario file describes, as data and pure functions.

==================  =============================================================================
module              holds
==================  =============================================================================
``plant``           the ESSVSC plant, Eq. (1)-(5) of the paper and Table 1 (:class:`PlantParams`)
``actuator``        the command limit, the delay and the valve spool between controller and plant
``sensors``         what the controller measures: noise, resolution, the velocity estimate
``signals``         references x_d(t) and disturbances f(t), the counter-based noise
``references``      references beyond the sine (steps, motion profile, CSV), tabulated on the grid
``integrators``     explicit Runge-Kutta steppers, their coefficients as data
``uncertainty``     the ``[uncertainty]`` section: distributions of plant and rig parameters
``scenario``        scenario files: parsing, checking, the shipped scenarios
``scenario_files``  where scenario files live and their names (imports nothing heavy)
``vecmath``         the math the lane kernel vectorises (arctangent, selects)
==================  =============================================================================

Nothing here imports the controllers, the simulator or the tuner.
"""
