# ARASH:ASiST mechanism: geometry, workspace, rigid-body parameter sets, joint losses.
#
# The single source of truth for every number of the mechanism (docs/spec/mechanism.md,
# paper Table II). SI units: m, rad, kg, kg m^2, N m, N. Joint order everywhere: [phi, psi, d].
# config/arash.urdf is generated from this file (python -m arash_dynamics.urdf); a test checks
# that the committed URDF matches it.

format_version: 1

gravity: 9.80665            # m/s^2, acts along -X of the paper's base frame (X up)

geometry:
  theta: 0.7330382858376184   # 42 deg, fixed inclination of the mechanism base, B -> M is Ry(theta)
  alpha: 0.8726646259971648   # 50 deg, parallelogram zero to tool axis
  l1: 0.006                   # paper Table II (the published code's l2 = 182 mm is not used)
  l2: 0.176
  l3: 0.050
  l4: 0.115                   # l1234 = l1+l2+l3+l4 = 0.347 m, base origin to RCM along M's z
  l5: 0.070                   # psi link to coupler / tool holder pivot
  lx46: 0.092981356           # second coupler pivot, in the psi link's frame
  lz46: 0.019283908

joints: [phi, psi, d]

# Paper Sec. III-B. The console's software limits and the emulator's end stops derive from this.
workspace:
  lower: [-0.7853981633974483, -0.5235987755982988, -0.027]   # -45 deg, -30 deg, -27 mm
  upper: [0.7853981633974483, 1.0471975511965976, 0.016]      #  45 deg,  60 deg,  16 mm

# |d| below this counts as "at the RCM" in inverse kinematics (phi, psi undetermined there).
rcm_tolerance: 1.0e-6       # m

# Rigid-body parameter sets. Bodies in the authors' numbering 0..7 (spec body table):
#   0 counterweight_arm, 1 yoke, 2 parallelogram_link, 3 parallelogram_link_2,
#   4 coupler_a, 5 coupler_b, 6 tool_holder, 7 insertion_carriage.
# com: centre of mass in the body's own frame [m].
# inertia: the six moments as listed in the published parameter files, about the centre of mass,
#   in the body frame. The tensor is [[ixx,-ixy,-ixz],[-ixy,iyy,-iyz],[-ixz,-iyz,izz]]
#   (listed products enter negated: the reading that reproduces the published simulation).
# A set may name another with `inherits:` and override psi0 and/or masses.
# A parameter file saved later (e.g. by identification) has the same layout as one entry below,
# with a top-level `name:`; load it with ConsoleModel.load(params="path/to/file.yaml").
parameter_sets:
  cad:
    description: nominal, from the CAD model
    psi0: -0.34906585       # rad (-20 deg), counterweight arm offset (the paper's gamma)
    bodies:
      - name: counterweight_arm
        mass: 0.73163251
        com: [-0.0393, 0.0, 0.0]
        inertia: {ixx: 0.00078532905, iyy: 0.00021881, izz: 0.00078669095, ixy: 2.7852846e-07, ixz: -1.9563811e-05, iyz: 4.6793288e-09}
      - name: yoke
        mass: 0.26543241
        com: [-0.00043869877, 0.0, 0.1069991]
        inertia: {ixx: 0.00013368658, iyy: 0.00117659, izz: 0.0011491634, ixy: -1.2784493e-07, ixz: 0.00012611901, iyz: -7.4614746e-09}
      - name: parallelogram_link
        mass: 0.03108984
        com: [0.019065226, 0.0, -0.013909607]
        inertia: {ixx: 1.5868697e-05, iyy: 3.388e-05, izz: 1.8441303e-05, ixy: 0.0, ixz: -9.0687898e-06, iyz: 0.0}
      - name: parallelogram_link_2
        mass: 0.03049235
        com: [0.047438312, 0.0, 0.0049896401]
        inertia: {ixx: 2.4802024e-05, iyy: 3.369e-05, izz: 1.3797976e-05, ixy: 0.0, ixz: -1.4997048e-05, iyz: 0.0}
      - name: coupler_a
        mass: 0.03682429
        com: [0.0021651127, 0.0, 0.081071094]
        inertia: {ixx: 1.0965377e-05, iyy: 8.556e-05, izz: 9.3834623e-05, ixy: 0.0, ixz: 9.1110086e-06, iyz: 0.0}
      - name: coupler_b
        mass: 0.02445166
        com: [0.0021207215, 0.0, 0.052857474]
        inertia: {ixx: 8.7285456e-06, iyy: 3.252e-05, izz: 3.9941454e-05, ixy: 0.0, ixz: 3.6261833e-06, iyz: 0.0}
      - name: tool_holder
        mass: 0.1729787
        com: [0.010419288, 0.0, -0.011475558]
        inertia: {ixx: 0.00013145415, iyy: 0.00025152, izz: 0.00014287585, ixy: 8.2434719e-07, ixz: -8.7520656e-05, iyz: 4.1853502e-08}
      - name: insertion_carriage
        mass: 0.06922699
        com: [-0.02728683, 0.0, 0.035783081]
        inertia: {ixx: 5.0630849e-05, iyy: 6.194e-05, izz: 1.5999151e-05, ixy: -1.4797611e-08, ixz: 1.6999753e-05, iyz: -1.676397e-08}
  identified:
    description: masses and psi0 calibrated on the real prototype; centres of mass and inertias of cad
    inherits: cad
    psi0: -0.44673
    masses: [0.78122, 0.52964, 0.050925, 0.032443, 0.018415, 0.012418, 0.26115, 0.039638]

# Identified on the prototype: tau_loss = viscous*qd + coulomb*sign(qd) + elasticity*q is the torque
# the actuators supply on top of the rigid-body dynamics. phi, psi: N m s/rad, N m, N m/rad; d: N s/m, N, N/m.
joint_losses:
  viscous: [0.0096, 0.0319, 8.6235]
  coulomb: [0.0, 0.0302, 0.2764]       # phi: not identified
  elasticity: [0.0, 0.1431, 23.7948]   # phi: not identified
