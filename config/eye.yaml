# The virtual eye the console trains on (arash_control.eye; docs/eye.md explains every block).
# Figures: docs/spec/eye.md (the spec's eye page, "spec" below) unless a comment says "chosen",
# in which case the comment gives the reason. SI units (m, N, N/m, N s/m); every position and
# direction in the URDF's base frame B of the paper (X up; config/arash.urdf, mechanism.yaml).
#
# Keys outside tools read (keep their names): globe.radius [m], globe.centre [m, base frame],
# retina.stiffness [N/m], render.force_gain [-].

format_version: 1

# ------------------------------------------------------------------------------------ geometry
# The port (the sclerotomy, the trocar in the sclera) is the console's RCM (spec, Geometry; the
# RCM itself comes from mechanism.yaml: l1234 [sin theta, 0, cos theta] = [0.23219, 0, 0.25787] m).
insertion:
  # Unit vector from the port into the eye: the tool axis pointing inward (d < 0, the long side
  # of d's workspace -27..16 mm) at the emulator's initial pose (phi, psi) = (0, 15 deg), the
  # middle of psi's range: -Ry(theta + alpha + psi) [0, 0, 1] = -[sin 107 deg, 0, cos 107 deg].
  direction: [-0.9563047559630355, 0.0, 0.29237170472273666]
  port_to_centre: 0.012            # m: the globe's centre lies one radius from the port (spec: axial length ~23.5 mm)

globe:
  radius: 0.012                    # m (spec: axial length about 23.5 mm, radius 11.75-12 mm)
  # m, base frame: port + port_to_centre * insertion.direction (the loader checks it to 1 um).
  centre: [0.22071266333496736, 0.0, 0.26137971489732864]
  # Unit vector from the centre toward the cornea (the anterior pole). Chosen so that the port
  # lies 47.9 deg from the anterior pole, in the base XZ plane: the limbus at asin(6/12) = 30 deg
  # (a cornea about 12 mm across; not in the spec) plus the port's 3.75 mm of arc behind it
  # (spec: 3.5-4 mm) = 17.9 deg. The eye then looks up (X) and away from the console: a supine
  # patient.
  anterior_axis: [0.8580207051864825, 0.0, 0.5136150985624266]

retina:
  # The retina lines the inner surface within this angle of the posterior pole (spec: "the
  # posterior inner surface"; chosen: the posterior hemisphere, which keeps the port (132 deg
  # from the posterior pole) and the anterior segment out of it).
  cap_half_angle: 1.5707963267948966   # rad (90 deg)
  thickness: 0.0003                # m (spec: 0.1-0.5 mm; the middle)
  # N/m. Chosen from the spec's forces over the retina's thickness: 7.5 mN (75 % of in-vitro
  # forces are below it) at 0.15 mm of indentation, the peel band's 10-20 mN at 0.2-0.4 mm.
  stiffness: 50.0
  # N s/m. Chosen: at the peeling speeds of 0.1-0.5 mm/s (spec) it adds 2-10 uN, below 0.1 %
  # of the band; rendered (x force_gain) it is 2 N s/m at the tip, below the d axis' 8.6 N s/m
  # of viscous loss, so it damps the contact without feeding encoder noise.
  damping: 0.02

lens:
  # The crystalline lens as a forbidden sphere (spec: behind the iris, a few mm in from the
  # limbus; touching it causes a cataract). Chosen: a bounding sphere of a lens about 9 mm
  # across and 4 mm thick whose centre is 5.5 mm behind the anterior pole (an anterior chamber
  # of about 3.5 mm plus half the thickness; not in the spec).
  radius: 0.0045                   # m
  depth: 0.0055                    # m from the anterior pole inward along -anterior_axis

# ------------------------------------------------------------------------------------- fixtures
# Virtual fixtures: forces the console renders (not tissue forces), each on or off per task
# (config/tasks.yaml). Stiff springs at the tip, along the region's normal.
fixtures:
  # N/m at the tip. Chosen: the tip stops within 1 mm of a region's boundary at the 2 N clip;
  # below the 17 kN/m that a 1 kHz wall on the d axis' 8.6 N s/m stays passive at (2 b / T).
  stiffness: 2000.0
  damping: 2.0                     # N s/m, only inside the region; unilateral like the tissue: max(0, k e + b e_dot)
  no_fly_margin: 0.0005            # m above the retina (chosen: the retina's greatest thickness, spec 0.1-0.5 mm)

# ------------------------------------------------------------------------------------ rendering
render:
  # Rendered force = force_gain x tissue force (force magnification: the spec's retina forces,
  # mostly below 7.5 mN, are below what a hand feels). Chosen: 100 renders 10 mN as 1 N (the
  # peel band's 5-15 mN as 0.5-1.5 N) and the retina at 5000 N/m, below the 17 kN/m of 2 b / T
  # and, with prediction_horizon below, stable at twice it too (docs/eye.md "Stability").
  force_gain: 100.0
  # N: the norm of the rendered force (tissue x gain + fixtures) is clipped here; the joint
  # efforts J^T F still pass the console's rated limits (console.yaml 0.5 N m, 0.5 N m, 5 N) and
  # guards. Chosen: 2 N leaves the d axis 3 N of its 5 N for gravity and the controller.
  force_clip: 2.0
  # s: the retina is rendered at the penetration predicted this far ahead, delta + ahead, ahead
  # Newton's quadratic through the last three STATEs' distances from the centre (gain x
  # max(0, k (delta + ahead) + b delta_dot), only while delta > 0; the logged tissue force stays
  # the measured law). Why: the board applies a COMMAND computed from STATE k from tick k + 1 and
  # holds it one tick (protocol.md), 1.5 T = 1.5 ms of delay, under which the wall's stiffness K
  # acts as a negative damping K x 1.5 T that limit-cycles the contact at twice force_gain
  # (docs/eye.md "Stability"; Diolaiti et al. 2006's bound K < B / (T/2 + t_d)). Chosen: 1 ms,
  # to where the tip is when the COMMAND takes force; in a 1-DOF sweep of 0.75-1.5 ms (linear and
  # quadratic) the most robust at twice the gain (+-8 % mass, +-20 % viscous loss): the full
  # 1.5 ms through the second difference amplifies the counts' quantisation past the no-chatter
  # verdict. At rest ahead = 0, so the static force stays gain k delta. 0 renders the measured
  # penetration (the law before issue 24's stabilisation); at most 0.01 s.
  prediction_horizon: 0.001

# ------------------------------------------------------------------------------ session index
index:
  # SQLite file of every session's task scores, one per lab; relative paths are from the
  # sessions folder ($ARASH_SESSIONS_DIR, default <repo>/sessions). The bags stay the source of
  # truth: ros_ws/progress.sh --rebuild DIR rebuilds it from a folder of bags.
  path: index.sqlite
