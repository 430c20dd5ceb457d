// How long the hand has held still: an observation key the simulator reports and the rule it
// counts by, shared with code that derives the count from recorded data. No MuJoCo here.
#pragma once

namespace flare::sim {

// The observation key counting the control steps in a row, up to the current one, over which the
// grip site moved less than kStillStepTol_m: how long the hand has held still, which one
// observation cannot show (the expert pauses 3-6 steps before it closes or lets go, docs/policy.md).
// It restarts at 0 on every reset and restored state.
inline constexpr char kStillStepsKey[] = "robot0_eef_still_steps";
inline constexpr double kStillStepTol_m = 0.001;
// The count after one more control step over which the grip site moved `displacement_m`: the one
// rule for the simulator and for data recorded without the key (policy::StillStepsOfTrajectory).
inline int NextStillSteps(int still_steps, double displacement_m) {
  return displacement_m < kStillStepTol_m ? still_steps + 1 : 0;
}

}  // namespace flare::sim
