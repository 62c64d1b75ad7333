"""Index constants of the flat arrays the rollout kernel works on (public: record columns).

The kernel (:mod:`twolink_gym._kernel`) takes per-arm parameters and state as rows of float64
arrays so that numba compiles one signature for every scenario and controller. These constants
name the columns; numba treats module-level integers as compile-time constants.

Public for reading records: ``R_*`` are the columns of ``BatchSimulator.step``'s full record
(``record=True``, also ``Rollout``'s arrays), ``RC_*`` those of the compact record
(``record="compact"``), ``STATUS_*`` the codes of ``BatchSimulator.status``. The other
constants (plant, configuration and state rows) are the kernel's own: build those arrays with
:mod:`twolink_gym.rollout`, not by hand.
"""

# --- per-arm plant, actuator and disturbance parameters: plant[n, P_*] ------------------------
# the true arm (payload folded into link 2): its ArmParams.dynamics_constants() a1, a2, a3
# [kg m^2], g b1, g b2 [N m], and the Coriolis mode
P_A1, P_A2, P_A3, P_GB1, P_GB2, P_MODE = 0, 1, 2, 3, 4, 5
P_J1, P_J2 = 6, 7  # reflected rotor inertia on the joint diagonal [kg m^2]
P_B1, P_B2 = 8, 9  # viscous friction [N m s/rad]
P_FC1, P_FC2 = 10, 11  # Coulomb friction [N m]
P_VEPS = 12  # velocity scale of the smoothed Coulomb term tanh(dq/v_eps) [rad/s]
P_TMAX1, P_TMAX2 = 13, 14  # torque limit [N m]
P_N1, P_N2 = 15, 16  # gear ratio
P_KT, P_R, P_LIND, P_VMAX, P_IMAX = 17, 18, 19, 20, 21  # motor: k_t [N m/A], R, L, supply, i_max
P_KP, P_KI = 22, 23  # current-loop PI gains [V/A], [V/(A s)]
P_D0 = 24  # 24, 25: constant external torque [N m]
P_DA = 26  # 26, 27: sinusoidal external torque amplitude [N m]
P_DW = 28  # 28, 29: its angular frequency [rad/s]
P_DP = 30  # 30, 31: its phase [rad]
# the loop's effects (twolink_gym.effects; every one off at its default, docs/model.md)
P_DELAY = 32  # loop delay in plant ticks (Timing.delay_us / plant step)
P_LAGA = 33  # 33, 34: first-order lag, exp(-h/T) per plant step h (0: no lag)
P_LAGC = 35  # 35, 36: its mean over a step, (T/h)(1 - exp(-h/T)) (0: no lag)
P_RESP = 37  # 37, 38: response factor k per control period (1: none)
P_TNOISE = 39  # 39, 40: torque noise standard deviation [N m]
P_RIPA = 41  # 41, 42: torque ripple amplitude [N m]
P_RIPH = 43  # 43, 44: ripple harmonic per joint radian: n * gear ratio [1/rad]
P_RIPP = 45  # 45, 46: ripple phase [rad]
P_QNOISE = 47  # 47, 48: angle noise standard deviation [rad]
P_DQNOISE = 49  # 49, 50: speed noise standard deviation [rad/s]
P_NPULSE = 51  # number of torque pulses (at most MAX_PULSES)
P_PULSE = 52  # 52..: pulse p at P_PULSE + 4 p: start [s], duration [s], size joint 1, 2 [N m]
MAX_PULSES = 8
N_PLANT = P_PULSE + 4 * MAX_PULSES

# --- controller's model of the arm: model[n, :] ------------------------------------------------
N_MODEL = 6  # a1, a2, a3, g b1, g b2, coriolis mode (as the plant's P_A1 .. P_MODE)

# --- shared float configuration: fcfg[F_*] -----------------------------------------------------
F_DT = 0  # plant step [s]
F_RES = 1  # Hall resolution at the joint [rad] (0: no quantisation)
F_TS = 2  # sensor period [s]
F_TC = 3  # control period [s]
F_VF = 4  # 4..8 velocity-filter biquad b0 b1 b2 a1 a2
F_VZ = 9  # 9..10 its steady state per unit input
F_AF = 11  # 11..15 angle-filter biquad
F_AZ = 16  # 16..17
F_CF = 18  # 18..22 current-feedback filter biquad (at the plant step)
F_CZ = 23  # 23..24
F_DQMAX = 25  # numerical guard on |dq| [rad/s] (the state has blown up)
F_QMAX = 26  # numerical guard on |q| [rad]
F_EMAX = 27  # Limits.max_error: tracking-error bound |q_d - q| per joint [rad]
F_VLIM = 28  # Limits.max_speed: joint-speed bound |dq| [rad/s]
N_FCFG = 29

# --- shared integer configuration: icfg[I_*] ---------------------------------------------------
I_SENS_TICKS = 0  # plant steps per sensor sample
I_CTRL_TICKS = 1  # plant steps per control update
I_EXACT = 2  # 1: the controller reads the true state (no Hall sensing)
I_FILT_VEL = 3  # 1: filter the sensed velocity
I_FILT_ANG = 4  # 1: filter the sensed angle too
I_ELEC = 5  # 1: simulate motor electrics and the current PI loop
N_ICFG = 6

# --- per-arm sensor (and current-loop) state: sens[n, S_*] ------------------------------------
S_QPREV = 0  # 0, 1: previous quantised angle
S_VZ = 2  # 2..5: velocity-filter state (z1, z2) per joint
S_AZ = 6  # 6..9: angle-filter state per joint
S_QOUT = 10  # 10, 11: sensed angle given to the controller
S_DQOUT = 12  # 12, 13: sensed velocity given to the controller
S_IINT = 14  # 14, 15: current-loop PI integrator [V]
S_CZ = 16  # 16..19: current-filter state per joint
S_IF = 20  # 20, 21: filtered current [A]
N_SENS = 22

# --- per-arm plant state: x[n, X_*] ------------------------------------------------------------
# q1, q2, dq1, dq2, i1, i2 (motor currents, used with the current loop)
N_X = 6

# --- per-arm effects stream key and state: fx[n, FX_*] (width FX_RING + 2 * ring length) -----
FX_KEY = 0  # 0, 1: the world's noise stream key (two 32-bit words, from its seed)
FX_LAG = 2  # 2, 3: first-order lag state [N m]
FX_RESP = 4  # 4, 5: response-factor state [N m]
FX_RING = 6  # 6..: ring of the last delay // control ticks + 2 commands, slot s of joint j at
# FX_RING + 2 s + j [N m]

# --- per-arm controller state: cstate[n, C_*] --------------------------------------------------
C_INT = 0  # 0, 1: integral term of the NSMC surface, Eq. (6)
C_V = 2  # 2, 3: super-twisting integrator
N_CSTATE = 4

# --- per-arm controller parameters: cparams[n, :], slot s of joint j at 2*s + j --------------
N_CPARAMS = 16

# --- recorded fields per control step: rec[n, k, R_*] -----------------------------------------
R_T = 0
R_Q = 1  # 1, 2 true angle
R_DQ = 3  # 3, 4 true velocity
R_QD = 5  # 5, 6 desired angle
R_DQD = 7  # 7, 8 desired velocity
R_TAU = 9  # 9, 10 torque command after saturation
R_QM = 11  # 11, 12 sensed angle
R_DQM = 13  # 13, 14 sensed velocity
R_F = 15  # 15, 16 sliding variable (f of Eq. 6, or s for conventional SMC)
R_TAUA = 17  # 17, 18 applied torque over the step's first plant tick: the command R_TAU after
# delay and response, plus ripple, torque noise and pulses (= R_TAU with every effect off)
N_REC = 19

# --- the compact record (what the metrics need): rec[n, k, RC_*] -------------------------------
RC_Q = 0  # 0, 1 true angle
RC_QD = 2  # 2, 3 desired angle
RC_TAU = 4  # 4, 5 torque command after saturation
N_REC_COMPACT = 6

REC_NONE, REC_FULL, REC_COMPACT = 0, 1, 2  # the kernel's record modes

# --- arm status --------------------------------------------------------------------------------
STATUS_OK = 0
STATUS_DIVERGED = 1  # the state is non-finite or beyond the numerical guards
STATUS_LOST_TRACKING = 2  # |q_d - q| > Limits.max_error on a joint, at a control step
STATUS_OVERSPEED = 3  # |dq| > Limits.max_speed on a joint, at a plant tick
