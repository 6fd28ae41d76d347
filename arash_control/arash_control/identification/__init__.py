"""Dynamic identification of the console, from the estimator to the bags. The estimator has no
rclpy, in the sections of the method:

* :mod:`.settings`: ``config/identification.yaml`` and :class:`~.settings.IdentificationError`;
* :mod:`.regressor`: the closed chain's regressor and its base parameters;
* :mod:`.samples`: recorded positions and efforts turned into samples (filter, differences);
* :mod:`.least_squares`: :func:`~.least_squares.identify`, the weighted least squares;
* :mod:`.consistency`: the base parameters turned into a physically consistent per-body set;
* :mod:`.validation`: figures on another session, the excitation's condition number;
* :mod:`.parameter_file`: the identified parameter file.

The truths identification is scored against (seeded consoles that are not their model) are the
model's: :mod:`arash_dynamics.truths`, which the emulator's plant imports too.

The tools: :mod:`.identify` (bags -> samples -> the identified parameter file,
``python -m arash_control.identification.identify``), :mod:`.report` (its plots), the excitation
trajectory (:mod:`.excitation_design`, :mod:`.excitation_condition`), emulated excitation
sessions (:mod:`.excitation_bag`) and the whole chain's benchmark (:mod:`.benchmark`).

The model identified (docs/spec/mechanism.md, eq. 11 and "Joint friction and cable elasticity")::

    tau = Y(q, qd, qdd) theta  +  Fv qd + Fc sign(qd) + Ke q

* ``theta`` (80,): the standard parameters of the eight bodies, each in its own frame, in
  Pinocchio's order ``[m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]`` with ``I``
  about the body frame's origin [kg, kg m, kg m^2].
* ``Y`` (3, 80): the closed chain's joint-torque regressor,
  ``Y = G^T Y_tree(G q, G qd, G qdd) A``: Pinocchio's ``computeJointTorqueRegressor`` on the
  expanded tree of :class:`~arash_dynamics.model.ConsoleModel` (5 joints, 50 parameters),
  projected with the model's constant map ``G`` (``q_tree = G q``), and ``A`` (50, 80) the linear
  map that lumps the bodies rigidly attached to one tree joint into that joint's inertia (each
  body moved from its own frame into the joint frame: parallel-axis theorem in the first-moment
  form). Because G has constant 0/+-1 entries, ``G^T rnea_tree(G q, G qd, G qdd) = tau`` and the
  regressor is exact; tests check ``Y theta`` against the model's inverse dynamics and against
  the independent implementation of the paper's equations.
* Base parameters: ``Y`` has rank ``r < 80`` (rigidly joined bodies, axes that do not move).
  A QR decomposition with column pivoting of ``Y`` stacked over random states (columns scaled to
  unit norm; tolerance ``base_parameters.qr_tolerance`` of ``config/identification.yaml``) gives
  ``r`` independent columns and ``beta = theta_1 + K_d theta_2`` with ``Y theta = Y_1 beta``.
* Joint losses: ``Fv``, ``Fc``, ``Ke`` per joint (9 more columns), constrained >= 0.

Data: :func:`~.samples.prepare_session` turns recorded positions (encoder-quantised) and efforts
into filtered samples: a symmetric FIR low-pass (Blackman windowed sinc, zero phase), applied to
the positions and, in parallel, to the efforts, then central differences for ``qd`` and ``qdd``,
the filter's edges dropped, decimated. :func:`~.least_squares.identify` solves weighted least
squares (weights ``1/sigma_j`` per joint), drops rows of joints moving slower than ``min_speed``
(stiction, the sign of the Coulomb term) and rejects outliers beyond ``outlier_sigma``; it
reports standard deviations and residuals, and turns the base parameters into a full per-body set
that is physically consistent (:func:`~.consistency.consistent_parameters`).
:func:`~.validation.validate` gives the figures on another session;
:func:`~.parameter_file.write_parameter_file` writes the file that ``ConsoleModel.load(params=)``
and the controller's ``model_params`` take.

Units: SI throughout (s, rad, m, kg, N m, N). Joint order ``[phi, psi, d]``.
"""
