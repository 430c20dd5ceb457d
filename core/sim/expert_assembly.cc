// Scripted expert for ThreePieceAssembly.
//
// The shared PhaseExpert runs a straight list of phases; this task needs a few branches (a missed
// grasp is retried, a piece that catches on the rim is lifted and re-aligned), so it has its own
// small phase machine with labelled jumps. The control law is PhaseExpert's: MimicGen's clipped
// delta toward a target recomputed from the measured scene every step, plus the integral term.
//
// Geometry the plan relies on (see ThreePieceXml in model_builder.cc):
//   base     frame at the plate centre, top at +0.019, hole +-0.057 (square, base yaw).
//   piece_1  frame at the plate centre, plate +-0.051 x +-0.017, ridge along local y at x = 0,
//            0.034 wide, top at +0.085. Resting in the hole its frame is at table + 0.017.
//   piece_2  frame at the centre of the 3x3x3 block, bottom at -0.06; slot along local x
//            (0.04 wide, 0.08 tall), top cube +0.06..+0.10. Seated its rows rest on the base top,
//            frame at base + 0.079.
// The hand is always kept pointing straight down with an explicit yaw (absolute orientation
// targets), so it cannot drift while carrying; the grasped piece's pose in the hand is measured
// every step.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <random>

#include "core/sim/expert_plan.h"
#include "core/sim/model_builder.h"
#include "core/sim/task_logic.h"

namespace flare::sim {
namespace {

// Grip heights keep both pads on the face of a single cube: where a pad straddles the seam
// between two of a piece's cubes, MuJoCo's box-box contact can push it along the seam and let it
// sink into the ridge (the grasp then holds nothing).
constexpr double kP1GraspHeight_m = 0.066;  // grip site above piece_1's frame: the ridge's upper cube
constexpr double kP2GraspHeight_m = 0.079;  // grip site above piece_2's frame: the top cube
constexpr double kP1RestAboveTable_m = 0.017;
constexpr double kP2SeatAboveBase_m = 0.079;
constexpr double kBaseTop_m = 0.019;  // above the base frame
constexpr double kRidgeTop_m = 0.085;  // above piece_1's frame
constexpr double kP2Bottom_m = 0.06;   // below piece_2's frame
constexpr double kP2Top_m = 0.10;      // above piece_2's frame

double WrapPi(double a) { return std::remainder(a, 2 * M_PI); }
// The angle a + k * period nearest to ref.
double WrapNear(double a, double period, double ref) { return a + period * std::round((ref - a) / period); }

// Grip-site orientation pointing straight down with the hand's x axis at `yaw` (fingers close
// along the hand's y axis, which is x turned by -90 degrees).
Eigen::Quaterniond Down(double yaw) {
  const double c = std::cos(yaw), s = std::sin(yaw);
  Eigen::Matrix3d R;
  R.col(0) = Eigen::Vector3d(c, s, 0);
  R.col(1) = Eigen::Vector3d(s, -c, 0);
  R.col(2) = Eigen::Vector3d(0, 0, -1);
  return Eigen::Quaterniond(R).normalized();
}

// Reach of the Panda (model_builder.cc's DH chain): the wrist point (link 6's origin) can be at
// most 0.7194 m from the shoulder (joint 2), at q4 = -0.47. Beyond q4 = -0.47 lies a second,
// stretched solution down to the q4 limit (-0.07, 0.705 m); an arm that ends up there cannot pull
// the hand back in (the OSC pushes q4 into its limit and stalls), so targets keep the wrist
// within 0.70 m, where only the bent solution exists.
const Eigen::Vector3d kShoulder_W(kRobotBaseX_m, 0.0, kRobotBaseZ_m + 0.333);
constexpr double kSiteToLink7_m = 0.1034 + 0.107;
// Wrist travel. For a hand pointing down, hand yaw ~= heading of the arm (joint 1, toward the
// hand) - q7 + pi/4, so q7's limits (+-2.897) allow hand yaws from 121 degrees below the heading
// to 211 degrees above it. Outside that window the OSC turns the hand with joints 5 and 6
// instead and the wrist folds up against its limits, so every yaw target stays inside it.
double Heading(const Eigen::Vector3d& p) { return std::atan2(p.y(), p.x() - kRobotBaseX_m); }
constexpr double kYawBelowHeading_rad = 116 * M_PI / 180, kYawAboveHeading_rad = 200 * M_PI / 180;
bool YawFeasible(double hand_yaw, const Eigen::Vector3d& p) {
  const double d = hand_yaw - Heading(p);
  return d >= -kYawBelowHeading_rad && d <= kYawAboveHeading_rad;
}
// The current hand yaw, unwrapped into the wrist's window.
double HandYawNow(const Pose& X_WE) {
  const double mid = 0.5 * (kYawAboveHeading_rad - kYawBelowHeading_rad);
  return Heading(X_WE.p) + WrapNear(YawOf(X_WE.q) - Heading(X_WE.p), 2 * M_PI, mid);
}
// Hand yaw (unwrapped) with the finger axis along `axis_yaw` (mod pi) at point p: the feasible one
// nearest the current hand yaw.
double HandYawForFingerAxis(double axis_yaw, const Pose& X_WE, const Eigen::Vector3d& p) {
  const double now = HandYawNow(X_WE);
  const double c0 = WrapNear(axis_yaw + M_PI / 2, M_PI, now);
  double best = c0, best_cost = 1e9;
  for (double c : {c0 - M_PI, c0, c0 + M_PI}) {
    const double cost = std::abs(c - now) + (YawFeasible(c, p) ? 0.0 : 100.0);
    if (cost < best_cost) {
      best_cost = cost;
      best = c;
    }
  }
  return best;
}
constexpr double kWristOffset_m = 0.088;
constexpr double kReachLimit_m = 0.700;  // wrist-to-shoulder, enforced on every target
constexpr double kReachPlan_m = 0.690;   // what grasp poses are planned for

double WristDistance(const Pose& X_WE) {
  const Eigen::Vector3d axis = X_WE.q * Eigen::Vector3d::UnitZ();  // flange toward the fingers
  const Eigen::Vector3d link7 = X_WE.p - kSiteToLink7_m * axis;
  const Eigen::Vector3d out = Horizontal(link7 - kShoulder_W);
  Eigen::Vector3d back = -(out - out.dot(axis) * axis);
  back.normalize();
  return (link7 + kWristOffset_m * back - kShoulder_W).norm();
}

// Pulls a target horizontally toward the robot until the wrist is within reach.
Pose ClampReach(Pose X) {
  for (int i = 0; i < 40 && WristDistance(X) > kReachLimit_m; ++i) {
    X.p -= 0.005 * Horizontal(X.p - kShoulder_W);
  }
  return X;
}

// Grasp orientation at grip point p: pointing down with the hand at `hand_yaw`, tilted about the
// finger axis (fingertips away from the robot) just enough that the wrist stays within reach.
Eigen::Quaterniond ReachableGrasp(const Eigen::Vector3d& p, double hand_yaw) {
  const Eigen::Quaterniond q0 = Down(hand_yaw);
  const Eigen::Vector3d a = q0 * Eigen::Vector3d::UnitY();
  const Eigen::Vector3d tips = a.cross(-Eigen::Vector3d::UnitZ());  // where +pitch moves the tips
  const double sign = tips.dot(Horizontal(p - kShoulder_W)) >= 0 ? 1.0 : -1.0;
  Eigen::Quaterniond q = q0;
  for (int deg = 0; deg <= 20; ++deg) {
    q = (Eigen::AngleAxisd(sign * deg * M_PI / 180, a) * q0).normalized();
    if (WristDistance(At(p, q)) <= kReachPlan_m) break;
  }
  return q;
}

struct APhase {
  std::string name;
  std::function<Pose(const Env&)> target;
  double gripper = kOpen;
  double pos_tol_m = 0.004;
  double rot_tol_rad = 0.05;
  int min_steps = 0;
  int max_steps = 60;
  double gain = 1.0;
  std::function<void(const Env&)> on_enter;
  // Optional extra completion test (checked after min_steps), e.g. "the piece has come to rest".
  std::function<bool(const Env&, int steps)> done;
  // Label of the phase to run next ("" = the following one); `reached` is false on a timeout.
  std::function<std::string(const Env&, bool reached)> next;
  double load_kg = 0.0;  // mass held while the gripper is closed (for the sag compensation)
};

class AssemblyExpert : public ScriptedExpert {
 public:
  AssemblyExpert(std::vector<APhase> phases, double speed) : phases_(std::move(phases)), speed_(speed) {}

  Action Act(const Env& env) override {
    const Pose X_WE = env.EefPose_W();
    for (int guard = 0; guard < 64 && index_ < phases_.size(); ++guard) {
      APhase& ph = phases_[index_];
      if (!entered_) {
        if (ph.on_enter) ph.on_enter(env);
        if (ph.gripper != last_gripper_) integral_m_.setZero();
        last_gripper_ = ph.gripper;
        entered_ = true;
        steps_in_phase_ = 0;
      }
      const Pose X_WT = ClampReach(ph.target(env));
      const double e_pos = (X_WT.p - X_WE.p).norm();
      const double e_rot = AngleBetween(X_WE.q, X_WT.q);
      const bool reached = e_pos < ph.pos_tol_m && e_rot < ph.rot_tol_rad;
      const bool extra = ph.done && steps_in_phase_ >= ph.min_steps && ph.done(env, steps_in_phase_);
      if ((reached && steps_in_phase_ >= ph.min_steps) || extra || steps_in_phase_ >= ph.max_steps) {
        const std::string label = ph.next ? ph.next(env, reached || extra) : "";
        entered_ = false;
        if (label.empty()) {
          ++index_;
        } else {
          index_ = IndexOf(label);
        }
        continue;
      }
      ++steps_in_phase_;
      const Eigen::Vector3d e = X_WT.p - X_WE.p;
      // The OSC compensates only the arm's own gravity, so a held piece sags by about
      // m g / (kp * Lambda_zz) (Lambda_zz ~ 3 kg here): 3 cm for piece_2 (1.4 kg), 1.3 cm for
      // piece_1. A feedforward takes up most of it; a slow integral trims the rest (a fast one
      // sets up a limit cycle with the OSC's lag).
      const double load_kg = ph.gripper > 0.0 ? ph.load_kg : 0.0;
      if (load_kg <= 0.0) {
        integral_m_.setZero();
      } else if (e.norm() < 0.05) {
        integral_m_ += 0.12 * e;
      } else {
        integral_m_ *= 0.9;
      }
      for (int i = 0; i < 3; ++i) integral_m_(i) = std::clamp(integral_m_(i), -0.03, 0.03);
      const Eigen::Vector3d feedforward(0, 0, load_kg * 9.81 / (150.0 * 3.0));
      if (std::getenv("TPA_DEBUG")) {
        std::fprintf(stderr, "    [%s %d] T=(%.3f %.3f %.3f) E=(%.3f %.3f %.3f) I=(%.3f %.3f %.3f) erot=%.3f\n", ph.name.c_str(), steps_in_phase_, X_WT.p.x(), X_WT.p.y(), X_WT.p.z(), X_WE.p.x(), X_WE.p.y(), X_WE.p.z(), integral_m_.x(), integral_m_.y(), integral_m_.z(), e_rot);
      }
      // The integral's correction is added after the phase's gain: it stands for the load, which
      // a slow phase has to carry as much as a fast one.
      Action a = ActionToward(X_WE, X_WT, ph.gripper, ph.gain * speed_);
      for (int i = 0; i < 3; ++i)
        a[i] = std::clamp(a[i] + (integral_m_(i) + feedforward(i)) / kActionPosScale_m, -1.0, 1.0);
      return a;
    }
    return ActionToward(X_WE, X_WE, last_gripper_);
  }
  bool Finished() const override { return index_ >= phases_.size(); }
  std::string PhaseName() const override { return index_ < phases_.size() ? phases_[index_].name : "done"; }

 private:
  size_t IndexOf(const std::string& label) const {
    for (size_t i = 0; i < phases_.size(); ++i)
      if (phases_[i].name == label) return i;
    return phases_.size();
  }

  std::vector<APhase> phases_;
  double speed_;
  size_t index_ = 0;
  Eigen::Vector3d integral_m_ = Eigen::Vector3d::Zero();
  double last_gripper_ = kOpen;
  bool entered_ = false;
  int steps_in_phase_ = 0;
};

// Hand target that brings the held object's frame to p_WO_goal, level, with yaw `yaw_goal`.
// The hand's orientation comes from the grasp as it was made (object level on the table, X_OE),
// corrected for any yaw slip since; its position from the object's measured offset, so the
// object's own frame lands on the goal even when it swings a little in the fingers.
Pose CarryLevel(const Env& env, const std::string& object, const Pose& X_OE, const Eigen::Vector3d& p_WO_goal,
                double yaw_goal) {
  const Pose X_WE = env.EefPose_W(), X_WO = env.ObjectPose_W(object);
  const Pose X_WO_nominal = Compose(X_WE, Inverse(X_OE));  // where the object would be if rigid
  const double slip = WrapPi(YawOf(X_WO.q) - YawOf(X_WO_nominal.q));
  const Eigen::Quaterniond q = (QuatFromYaw(yaw_goal - slip) * X_OE.q).normalized();
  const Eigen::Quaterniond turn = q * X_WE.q.conjugate();
  return At(p_WO_goal - turn * (X_WO.p - X_WE.p), q);
}

// Per-episode state shared by the phases.
struct Memo {
  Pose X_OE;  // the hand in the held object's frame, as grasped
  Eigen::Vector3d grasp_p = Eigen::Vector3d::Zero();  // grip site at the grasp
  Eigen::Quaterniond grasp_q = Eigen::Quaterniond::Identity();  // orientation of the current pick
  double grasp_yaw = 0;  // its hand yaw (unwrapped, see HandYawNow)
  double p1_goal_yaw = 0;     // piece_1's yaw in the base
  double lift_ref_z = 0;      // object height at the grasp
  int tries_1 = 0, tries_2 = 0, inserts_1 = 0, seats_2 = 0;
  double last_z = 0;
  int still_steps = 0;
  bool centred = false;  // over the object during a descent
};

// Counts steps during which `object` has not moved down (for "has it come to rest" tests).
bool Settled(const Env& env, const std::string& object, Memo& m, double eps_m, int need) {
  const double z = env.ObjectPose_W(object).p.z();
  if (z > m.last_z - eps_m) {
    ++m.still_steps;
  } else {
    m.still_steps = 0;
  }
  m.last_z = z;
  return m.still_steps >= need;
}

// Pick `object` from the top: approach high, hover, descend to `grasp_h` above its frame, close,
// lift a little and check that it came along (else open and try again), then raise to lift_z.
void AddPickPhases(std::vector<APhase>& plan, const std::string& object, double grasp_h, double top_h,
                   double finger_room, double pad_room, double lift_z,
                   const Style& st, std::shared_ptr<Memo> m, std::function<double(const Env&)> choose_hand_yaw,
                   int* tries) {
  const double safe_z = kTableTop_m + 0.19;  // fingertips clear piece_2's top (table + 0.16)
  plan.push_back({"approach_" + object,
                  [=](const Env& env) {
                    const Pose X = env.ObjectPose_W(object), E = env.EefPose_W();
                    const Eigen::Vector3d hover = X.p + Eigen::Vector3d(0, 0, grasp_h + st.hover_m);
                    // Stay high until nearly above the object, so the fingers sweep over neighbours.
                    const double dxy = std::hypot(hover.x() - E.p.x(), hover.y() - E.p.y());
                    Eigen::Vector3d p = hover;
                    if (dxy > 0.03) p.z() = std::max(hover.z(), safe_z);
                    return At(p, m->grasp_q);
                  },
                  st.open, 0.005, 0.05, 0, 90, 1.0, [=](const Env& env) {
                    const Pose X = env.ObjectPose_W(object);
                    m->grasp_yaw = choose_hand_yaw(env);
                    m->grasp_q = ReachableGrasp(X.p + Eigen::Vector3d(0, 0, grasp_h), m->grasp_yaw);
                  }});
  plan.push_back({"descend_" + object,
                  [=](const Env& env) {
                    // Go below the object's top only while centred over it (across the fingers;
                    // the pads' width direction has more room), so a finger never lands on the
                    // top and shoves the object.
                    const Pose X = env.ObjectPose_W(object), E = env.EefPose_W();
                    Eigen::Vector3d d = X.p - E.p;
                    d.z() = 0;
                    const double e_fingers = std::abs(d.dot(Horizontal(m->grasp_q * Eigen::Vector3d::UnitY())));
                    const double e_pads = std::abs(d.dot(Horizontal(m->grasp_q * Eigen::Vector3d::UnitX())));
                    if (e_fingers < 0.6 * finger_room && e_pads < 0.6 * pad_room) m->centred = true;
                    if (e_fingers > finger_room || e_pads > pad_room) m->centred = false;
                    const double dz = m->centred ? grasp_h + st.grasp_dz_m : top_h + 0.02;
                    return At(X.p + Eigen::Vector3d(0, 0, dz), m->grasp_q);
                  },
                  // Done only at the grasp height (holding above the top is no arrival).
                  st.open, -1.0, 0.04, 0, 50, 0.8, [=](const Env&) { m->centred = false; },
                  [=](const Env& env, int) {
                    const Pose X = env.ObjectPose_W(object), E = env.EefPose_W();
                    const Eigen::Vector3d p = X.p + Eigen::Vector3d(0, 0, grasp_h + st.grasp_dz_m);
                    return m->centred && std::abs(p.z() - E.p.z()) < 0.003 && AngleBetween(E.q, m->grasp_q) < 0.04;
                  }});
  plan.push_back({"close_" + object,
                  [=](const Env& env) {
                    const Pose X = env.ObjectPose_W(object);
                    return At(X.p + Eigen::Vector3d(0, 0, grasp_h + st.grasp_dz_m), m->grasp_q);
                  },
                  kClose, 1.0, 10.0, st.pause_steps + 4, st.pause_steps + 4, 1.0,
                  [=](const Env& env) { m->lift_ref_z = env.ObjectPose_W(object).p.z(); }});
  plan.push_back({"lift_" + object,
                  [=](const Env& env) {
                    return At(Eigen::Vector3d(m->grasp_p.x(), m->grasp_p.y(), m->lift_ref_z + grasp_h + 0.05), m->grasp_q);
                  },
                  kClose, 0.01, 0.06, 0, 25, 1.0,
                  [=](const Env& env) {
                    m->X_OE = Compose(Inverse(env.ObjectPose_W(object)), env.EefPose_W());
                    m->grasp_p = env.EefPose_W().p;
                  },
                  [=](const Env& env, int) {
                    return env.IsGrasping(object) && env.ObjectPose_W(object).p.z() > m->lift_ref_z + 0.03;
                  },
                  [=](const Env& env, bool) -> std::string {
                    const bool ok = env.IsGrasping(object) && env.ObjectPose_W(object).p.z() > m->lift_ref_z + 0.025;
                    if (ok || *tries >= 3) return "";
                    ++*tries;
                    return "regrasp_" + object;
                  }});
  plan.push_back({"raise_" + object,
                  [=](const Env& env) {
                    return At(Eigen::Vector3d(m->grasp_p.x(), m->grasp_p.y(), lift_z), m->grasp_q);
                  },
                  kClose, 0.015, 1.0, 0, 30});
}

void AddRegrasp(std::vector<APhase>& plan, const std::string& object, const Style& st, std::shared_ptr<Memo> m) {
  auto hold = std::make_shared<Pose>();
  plan.push_back({"regrasp_" + object, [=](const Env&) { return *hold; }, st.open, 1.0, 10.0, st.pause_steps + 2,
                  st.pause_steps + 2, 1.0,
                  [=](const Env& env) {
                    *hold = env.EefPose_W();
                    hold->p.z() += 0.03;
                    hold->q = m->grasp_q;
                  },
                  nullptr, [=](const Env&, bool) -> std::string { return "approach_" + object; }});
}

}  // namespace

// Where a held piece goes: its frame's resting position and yaw, the height above that at which
// it starts to engage (plate in the hole, slot over the ridge), and the directions in which it
// must be aligned before it may go lower.
struct Seat {
  Eigen::Vector3d p_WO;
  double yaw = 0;
  double engage_m = 0;
  Eigen::Vector3d across = Eigen::Vector3d::UnitX();  // tight direction (unit, horizontal)
};
struct SeatTolerance {
  double across_m, along_m, yaw_rad;  // to start going down; 1.8 times these to stop again
  double ref_below_m;                 // alignment is measured at this depth below the frame
};

// Lowers the held piece into its seat like a funnel: it descends only while it is aligned (and,
// once engaged, keeps going); if it comes to rest short of the seat it is lifted clear, aligned
// again and retried.
void AddSeat(std::vector<APhase>& plan, const std::string& name, const std::string& object,
             std::shared_ptr<Memo> m, std::function<Seat(const Env&)> seat, SeatTolerance tol, int* retries) {
  auto aligned = std::make_shared<bool>(false);
  plan.push_back(
      {name,
       [=](const Env& env) {
         const Seat g = seat(env);
         const Pose X = env.ObjectPose_W(object);
         const Eigen::Vector3d ref = X.p + X.q * Eigen::Vector3d(0, 0, -tol.ref_below_m);
         Eigen::Vector3d e = g.p_WO - ref;
         e.z() = 0;
         const Eigen::Vector3d along = Eigen::Vector3d::UnitZ().cross(g.across);
         const double e_across = std::abs(e.dot(g.across)), e_along = std::abs(e.dot(along));
         const double e_yaw = std::abs(WrapPi(YawOf(X.q) - g.yaw));
         const bool engaged = X.p.z() < g.p_WO.z() + g.engage_m - 0.004;
         if (e_across < tol.across_m && e_along < tol.along_m && e_yaw < tol.yaw_rad) *aligned = true;
         if (!engaged && (e_across > 1.8 * tol.across_m || e_along > 1.8 * tol.along_m || e_yaw > 1.8 * tol.yaw_rad))
           *aligned = false;
         Eigen::Vector3d goal = X.p + e;  // moves the reference point over the seat
         goal.z() = *aligned ? g.p_WO.z() - 0.006 : g.p_WO.z() + g.engage_m + 0.012;
         return CarryLevel(env, object, m->X_OE, goal, g.yaw);
       },
       kClose, 0.002, 0.03, 0, 90, 0.6,
       [=](const Env&) {
         *aligned = false;
         m->still_steps = 0;
         m->last_z = 10;
       },
       [=](const Env& env, int steps) {
         const Seat g = seat(env);
         const double z = env.ObjectPose_W(object).p.z();
         if (z < g.p_WO.z() + 0.003) return true;
         // Come to rest on something (rim, ridge, or deep enough to be seated)?
         const bool settled = Settled(env, object, *m, 0.0005, 5);
         return *aligned && steps > 6 && settled && z < g.p_WO.z() + g.engage_m + 0.006;
       },
       [=](const Env& env, bool) -> std::string {
         const double z = env.ObjectPose_W(object).p.z(), rest = seat(env).p_WO.z();
         if (z < rest + 0.008) return "";
         // Resting on the rim or the ridge (or out of time in this phase): lift clear, align and
         // try again. Never let go in the air.
         ++*retries;
         return name;
       }});
}

std::unique_ptr<ScriptedExpert> MakeThreePieceExpert(const Style& st) {
  auto m = std::make_shared<Memo>();
  std::vector<APhase> plan;
  const double table = kTableTop_m;

  // ---- Piece 1: grasp the ridge, fingers across it (along local x). ----
  // Along the ridge the pads must stay on its middle cube (+-0.017) to keep off the seams.
  AddPickPhases(plan, "piece_1", kP1GraspHeight_m, kRidgeTop_m, 0.006, 0.006, table + 0.25, st, m,
                [](const Env& env) {
                  const Pose X = env.ObjectPose_W("piece_1");
                  return HandYawForFingerAxis(YawOf(X.q), env.EefPose_W(), X.p);
                },
                &m->tries_1);
  auto p1_goal = [](const Env& env) {
    const Pose base = env.ObjectPose_W("base");
    return Eigen::Vector3d(base.p.x(), base.p.y(), base.p.z() - kBaseTop_m + kP1RestAboveTable_m);
  };
  // Piece_1's yaw in the base: a multiple of 90 degrees from the base's, chosen so that piece_2
  // (slot along its local x) then fits over the ridge (local y) without turning.
  auto choose_p1_yaw = [m, p1_goal](const Env& env) {
    const double base_yaw = YawOf(env.ObjectPose_W("base").q);
    const double p1 = YawOf(env.ObjectPose_W("piece_1").q), p2 = YawOf(env.ObjectPose_W("piece_2").q);
    const double want = WrapNear(p2 - M_PI / 2, M_PI, p1);
    const double c0 = WrapNear(base_yaw, M_PI / 2, want);
    const Eigen::Vector3d goal = p1_goal(env);
    const double hand_now = HandYawNow(env.EefPose_W());
    double best = c0, best_cost = 1e9;
    for (double cand : {c0, c0 + M_PI, c0 - M_PI}) {
      const double turn = WrapPi(cand - p1);
      // Of two equal turns take the one that leaves the wrist (q7) further from its lower limit.
      const double d = hand_now + turn - Heading(goal);
      double cost = std::round(std::abs(turn) * 180 / M_PI) + (d < 0 ? 0.5 : 0.0);
      if (!YawFeasible(hand_now + turn, goal)) cost += 1000;
      if (cost < best_cost) {
        best_cost = cost;
        best = p1 + turn;
      }
    }
    m->p1_goal_yaw = best;
  };
  auto travel1 = std::make_shared<double>(0.0);
  plan.push_back({"carry_piece_1",
                  [=](const Env& env) {
                    Eigen::Vector3d g = p1_goal(env);
                    g.z() += 2 * kBaseTop_m + 0.012;
                    Pose X = CarryLevel(env, "piece_1", m->X_OE, g, m->p1_goal_yaw);
                    X.p.z() = std::max(X.p.z(), *travel1);
                    return X;
                  },
                  kClose, 0.012, 0.08, 0, 120, 1.0,
                  [=](const Env& env) {
                    choose_p1_yaw(env);
                    *travel1 = env.EefPose_W().p.z();
                  }});
  AddSeat(plan, "insert_piece_1", "piece_1", m,
          [=](const Env& env) {
            Seat g;
            g.p_WO = p1_goal(env);
            g.yaw = m->p1_goal_yaw;
            g.engage_m = 2 * kBaseTop_m;  // the plate's bottom reaches the base's top
            g.across = Horizontal(env.ObjectPose_W("base").q * Eigen::Vector3d::UnitX());
            return g;
          },
          SeatTolerance{0.0025, 0.0025, 3.0 * M_PI / 180, 0.0}, &m->inserts_1);
  plan.push_back({"release_piece_1", [](const Env& env) { return env.EefPose_W(); }, st.open, 1.0, 10.0,
                  st.pause_steps + 2, st.pause_steps + 2});
  auto retreat1 = std::make_shared<Pose>();
  plan.push_back({"retreat_piece_1", [=](const Env&) { return *retreat1; }, st.open, 0.015, 0.1, 0, 25, 1.0,
                  [=](const Env& env) {
                    *retreat1 = env.EefPose_W();
                    retreat1->p.z() += 0.08;
                  }});

  // ---- Piece 2: grasp the top cube; its slot goes over the ridge. ----
  AddPickPhases(plan, "piece_2", kP2GraspHeight_m, kP2Top_m, 0.004, 0.006, table + 0.28, st, m,
                [](const Env& env) {
                  // The top cube is square. Close across the slot when that grasp is within reach:
                  // the block then swings (elastically, about the finger axis) along the slot,
                  // where it has room. A far block is taken along the slot with the hand tilted.
                  const Pose X = env.ObjectPose_W("piece_2");
                  const double yaw = YawOf(X.q);
                  const Eigen::Vector3d p = X.p + Eigen::Vector3d(0, 0, kP2GraspHeight_m);
                  const double across = HandYawForFingerAxis(yaw + M_PI / 2, env.EefPose_W(), X.p);
                  if (WristDistance(At(p, Down(across))) <= kReachPlan_m) return across;
                  return HandYawForFingerAxis(yaw, env.EefPose_W(), X.p);
                },
                &m->tries_2);
  auto p2_goal = [](const Env& env) {
    const Pose base = env.ObjectPose_W("base"), p1 = env.ObjectPose_W("piece_1");
    return Eigen::Vector3d(p1.p.x(), p1.p.y(), base.p.z() + kP2SeatAboveBase_m);
  };
  auto p2_yaw = [](const Env& env) {
    const double p1 = YawOf(env.ObjectPose_W("piece_1").q), p2 = YawOf(env.ObjectPose_W("piece_2").q);
    return WrapNear(p1 + M_PI / 2, M_PI, p2);
  };
  const double clear2 = kRidgeTop_m + kP2Bottom_m;  // piece_2's frame above piece_1's where it clears the ridge
  auto travel2 = std::make_shared<double>(0.0);
  plan.push_back({"carry_piece_2",
                  [=](const Env& env) {
                    Eigen::Vector3d g = p2_goal(env);
                    g.z() = std::max(g.z(), env.ObjectPose_W("piece_1").p.z() + clear2) + 0.012;
                    Pose X = CarryLevel(env, "piece_2", m->X_OE, g, p2_yaw(env));
                    X.p.z() = std::max(X.p.z(), *travel2);
                    return X;
                  },
                  kClose, 0.012, 0.08, 0, 120, 1.0, [=](const Env& env) { *travel2 = env.EefPose_W().p.z(); }});
  AddSeat(plan, "lower_piece_2", "piece_2", m,
          [=](const Env& env) {
            const Pose p1 = env.ObjectPose_W("piece_1");
            Seat g;
            g.p_WO = p2_goal(env);
            g.yaw = p2_yaw(env);
            g.engage_m = p1.p.z() + clear2 - g.p_WO.z();  // the rows' bottom reaches the ridge's top
            g.across = Horizontal(p1.q * Eigen::Vector3d::UnitX());
            return g;
          },
          SeatTolerance{0.0012, 0.004, 1.5 * M_PI / 180, kP2Bottom_m}, &m->seats_2);
  plan.push_back({"release_piece_2", [](const Env& env) { return env.EefPose_W(); }, st.open, 1.0, 10.0,
                  st.pause_steps + 2, st.pause_steps + 2});
  auto retreat2 = std::make_shared<Pose>();
  plan.push_back({"retreat_piece_2", [=](const Env&) { return *retreat2; }, st.open, 0.015, 0.1, 0, 30, 1.0,
                  [=](const Env& env) {
                    *retreat2 = env.EefPose_W();
                    retreat2->p.z() += 0.08;
                  },
                  nullptr, [](const Env&, bool) -> std::string { return "end"; }});
  // Jump targets for missed grasps (reached only by label).
  AddRegrasp(plan, "piece_1", st, m);
  AddRegrasp(plan, "piece_2", st, m);
  plan.push_back({"end", [](const Env& env) { return env.EefPose_W(); }, st.open, 1.0, 10.0, 1000, 1000});
  // Loads (density 1000): piece_1 is 15 cubes of 34 mm, piece_2 22 cubes of 40 mm. While closing
  // the piece still stands on the table.
  for (APhase& ph : plan) {
    if (ph.gripper <= 0.0 || ph.name.rfind("close_", 0) == 0) continue;
    if (ph.name.size() > 7 && ph.name.compare(ph.name.size() - 7, 7, "piece_1") == 0) ph.load_kg = 15 * std::pow(0.034, 3) * 1000;
    if (ph.name.size() > 7 && ph.name.compare(ph.name.size() - 7, 7, "piece_2") == 0) ph.load_kg = 22 * std::pow(0.04, 3) * 1000;
  }
  return std::unique_ptr<ScriptedExpert>(new AssemblyExpert(std::move(plan), st.speed));
}

}  // namespace flare::sim
