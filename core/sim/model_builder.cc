#include "core/sim/model_builder.h"

#include <cmath>
#include <sstream>

#include "absl/strings/str_format.h"

namespace flare::sim {
namespace {

// Geoms of the robot: contype 2 / conaffinity 0, so they touch the table and objects but not
// each other (self-collision is not modelled, as in robosuite's default Panda).
constexpr const char* kRobotGeomClass = "contype=\"2\" conaffinity=\"0\"";

std::string Box(const std::string& name, double x, double y, double z, double hx, double hy, double hz,
                const std::string& rgba, const std::string& extra = "") {
  return absl::StrFormat(
      "<geom name=\"%s\" type=\"box\" pos=\"%.5f %.5f %.5f\" size=\"%.5f %.5f %.5f\" rgba=\"%s\" %s/>\n", name, x, y, z,
      hx, hy, hz, rgba, extra);
}

// The Panda, body frames from the modified (Craig) DH parameters: each joint frame is
// RotX(alpha) TransX(a) RotZ(q) TransZ(d) from the previous one, so the body offset is
// (a, -sin(alpha) d, cos(alpha) d) with orientation RotX(alpha), and the joint turns about local z.
std::string PandaXml() {
  const double a[7] = {0, 0, 0, 0.0825, -0.0825, 0, 0.088};
  const double d[7] = {0.333, 0, 0.316, 0, 0.384, 0, 0};
  const double alpha[7] = {0, -M_PI / 2, M_PI / 2, M_PI / 2, -M_PI / 2, M_PI / 2, M_PI / 2};
  const double lo[7] = {-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973};
  const double hi[7] = {2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973};
  const double mass_kg[7] = {4.97, 0.647, 3.23, 3.59, 1.23, 1.67, 0.735};
  // Link shapes as capsules between points in each link's own frame.
  const char* link_geoms[7] = {
      "fromto=\"0 0 -0.19 0 0 -0.02\" size=\"0.06\"",
      "fromto=\"0 0 0 0 -0.2 0\" size=\"0.06\"",
      "fromto=\"0 0 -0.12 0 0 0\" size=\"0.055\"",
      "fromto=\"0 0 0 -0.0825 0.12 0\" size=\"0.055\"",
      "fromto=\"0 0 -0.26 0 0 -0.06\" size=\"0.05\"",
      "fromto=\"0 0 0 0.088 0 0\" size=\"0.05\"",
      "fromto=\"0 0 0 0 0 0.08\" size=\"0.045\""};
  std::ostringstream xml;
  xml << absl::StrFormat("<body name=\"robot0_base\" pos=\"%.4f 0 %.4f\">\n", kRobotBaseX_m, kRobotBaseZ_m);
  xml << "<inertial pos=\"0 0 0.05\" mass=\"4\" diaginertia=\"0.02 0.02 0.02\"/>\n";
  xml << "<geom type=\"cylinder\" pos=\"0 0 0.07\" size=\"0.07 0.07\" rgba=\"0.9 0.9 0.9 1\" " << kRobotGeomClass
      << "/>\n";
  // A pedestal down to the floor, visual only.
  xml << "<geom type=\"box\" pos=\"0 0 -0.456\" size=\"0.1 0.1 0.456\" rgba=\"0.3 0.3 0.3 1\" contype=\"0\" "
         "conaffinity=\"0\"/>\n";
  for (int i = 0; i < 7; ++i) {
    const double px = a[i], py = -std::sin(alpha[i]) * d[i], pz = std::cos(alpha[i]) * d[i];
    xml << absl::StrFormat("<body name=\"robot0_link%d\" pos=\"%.6f %.6f %.6f\" quat=\"%.8f %.8f 0 0\">\n", i + 1, px,
                           py, pz, std::cos(alpha[i] / 2), std::sin(alpha[i] / 2));
    const double I = mass_kg[i] * 0.004;
    xml << absl::StrFormat("<inertial pos=\"0 0 0\" mass=\"%.3f\" diaginertia=\"%.5f %.5f %.5f\"/>\n", mass_kg[i], I, I,
                           0.6 * I);
    const double damping = i >= 5 ? 0.01 : 0.1;
    xml << absl::StrFormat(
        "<joint name=\"robot0_joint%d\" axis=\"0 0 1\" range=\"%.4f %.4f\" limited=\"true\" damping=\"%.3f\" "
        "armature=\"0.1\"/>\n",
        i + 1, lo[i], hi[i], damping);
    xml << "<geom type=\"capsule\" " << link_geoms[i] << " rgba=\"0.95 0.95 0.95 1\" " << kRobotGeomClass << "/>\n";
  }
  // Hand at the flange, turned -45 degrees about z as on the real Panda.
  xml << "<body name=\"robot0_hand\" pos=\"0 0 0.107\" quat=\"0.92387953 0 0 -0.38268343\">\n";
  xml << "<inertial pos=\"0 0 0.03\" mass=\"0.73\" diaginertia=\"0.001 0.0025 0.0017\"/>\n";
  xml << "<geom type=\"box\" pos=\"0 0 0.03\" size=\"0.02 0.1 0.025\" rgba=\"0.9 0.9 0.9 1\" " << kRobotGeomClass
      << "/>\n";
  xml << "<site name=\"grip_site\" pos=\"0 0 0.1034\" size=\"0.004\" rgba=\"1 0 0 0.5\" group=\"3\"/>\n";
  xml << "<camera name=\"robot0_eye_in_hand\" pos=\"0.06 0 0.03\" xyaxes=\"0 1 0 1 0 0\" fovy=\"75\"/>\n";
  // Two fingers on slide joints; inner pad faces sit at y = +-q. The pads' contacts are stiff and
  // dominate the mix (solmix): with soft contacts a 40 N squeeze pushes the pads centimetres into a
  // light object such as the 9 g coffee pod, which then slips out. Being stiff they rest almost
  // exactly on the surface, so contacts are reported within 1 mm (margin) but push only on
  // penetration (gap): the grasp check sees a pad that touches.
  for (int side = 0; side < 2; ++side) {
    const double s = side == 0 ? 1.0 : -1.0;
    const char* nm = side == 0 ? "left" : "right";
    xml << absl::StrFormat("<body name=\"robot0_finger_%s\" pos=\"0 0 0.0584\">\n", nm);
    xml << "<inertial pos=\"0 0 0.03\" mass=\"0.1\" diaginertia=\"0.0001 0.0001 0.0001\"/>\n";
    xml << absl::StrFormat(
        "<joint name=\"robot0_finger_joint_%s\" type=\"slide\" axis=\"0 %.0f 0\" range=\"0 %.3f\" limited=\"true\" "
        "damping=\"20\" armature=\"0.01\"/>\n",
        nm, s, kFingerMaxOpening_m);
    xml << absl::StrFormat(
        "<geom name=\"robot0_finger_%s_body\" type=\"box\" pos=\"0 %.4f 0.024\" size=\"0.01 0.007 0.024\" "
        "rgba=\"0.2 0.2 0.2 1\" %s/>\n",
        nm, s * 0.011, kRobotGeomClass);
    xml << absl::StrFormat(
        "<geom name=\"robot0_pad_%s\" type=\"box\" pos=\"0 %.4f 0.042\" size=\"0.009 0.002 0.012\" rgba=\"0.1 0.1 0.1 "
        "1\" friction=\"2 0.05 0.001\" condim=\"4\" solref=\"0.004 1\" solimp=\"0.99 0.999 0.001\" solmix=\"1000\" "
        "%s/>\n",
        nm, s * 0.002, kRobotGeomClass);
    xml << "</body>\n";
  }
  xml << "</body>\n";  // hand
  for (int i = 0; i < 7; ++i) xml << "</body>\n";
  xml << "</body>\n";  // base
  return xml.str();
}

std::string Actuators() {
  std::ostringstream xml;
  xml << "<actuator>\n";
  const double torque_limit[7] = {87, 87, 87, 87, 12, 12, 12};
  for (int i = 0; i < 7; ++i) {
    xml << absl::StrFormat(
        "<motor name=\"robot0_torque%d\" joint=\"robot0_joint%d\" ctrllimited=\"true\" ctrlrange=\"-%.0f %.0f\"/>\n",
        i + 1, i + 1, torque_limit[i], torque_limit[i]);
  }
  for (const char* nm : {"left", "right"}) {
    xml << absl::StrFormat(
        "<position name=\"robot0_gripper_%s\" joint=\"robot0_finger_joint_%s\" kp=\"1000\" ctrllimited=\"true\" "
        "ctrlrange=\"0 %.3f\" forcelimited=\"true\" forcerange=\"-40 40\"/>\n",
        nm, nm, kFingerMaxOpening_m);
  }
  xml << "</actuator>\n";
  return xml.str();
}

constexpr const char* kObjectPhysics =
    "friction=\"1 0.005 0.0001\" solref=\"0.02 1\" solimp=\"0.9 0.95 0.001\" condim=\"4\" contype=\"1\" "
    "conaffinity=\"3\"";

std::string Cube(const std::string& name, double half_m, const std::string& rgba) {
  return absl::StrFormat(
      "<body name=\"%s\" pos=\"0 0 1\"><freejoint name=\"%s_joint\"/>\n<geom name=\"%s_geom\" type=\"box\" size=\"%.4f "
      "%.4f %.4f\" rgba=\"%s\" density=\"1000\" %s/></body>\n",
      name, name, name, half_m, half_m, half_m, rgba, kObjectPhysics);
}

ObjectInfo CubeInfo(const std::string& name, double half_m) {
  return ObjectInfo{name, half_m * M_SQRT2, half_m, ObjectInfo::Symmetry::kFacesAlike};
}

std::string CoffeeXml() {
  std::ostringstream xml;
  const std::string machine_physics =
      "density=\"1000\" solref=\"0.001 1\" solimp=\"0.998 0.998 0.001\" condim=\"4\" contype=\"1\" conaffinity=\"3\"";
  xml << "<body name=\"coffee_machine\" pos=\"0 0 0\"><freejoint name=\"coffee_machine_joint\"/>\n";
  // Body box shortened in y so its front face meets the holder's back (see docs/deviations.md).
  xml << Box("coffee_body", 0, -0.01195, 0.1105, 0.0865, 0.08855, 0.1105, "0.25 0.25 0.3 1", machine_physics);
  xml << Box("coffee_base", 0, 0.1061, 0.005, 0.042, 0.05, 0.005, "0.3 0.3 0.35 1", machine_physics);
  // Pod holder: a ring of 12 boxes and a floor.
  const double cx = kCoffeeHolderCenter_m[0], cy = kCoffeeHolderCenter_m[1], cz = kCoffeeHolderCenter_m[2];
  const double r_in = kCoffeeHolderInnerRadius_m, wall = 0.005, hh = 0.028;
  for (int k = 0; k < 12; ++k) {
    const double th = 2 * M_PI * k / 12;
    const double rc = r_in + wall / 2;
    xml << absl::StrFormat(
        "<geom name=\"coffee_holder_wall%d\" type=\"box\" pos=\"%.5f %.5f %.5f\" size=\"%.5f %.5f %.5f\" "
        "euler=\"0 0 %.5f\" rgba=\"0.6 0.6 0.65 1\" %s/>\n",
        k, cx + rc * std::cos(th), cy + rc * std::sin(th), cz, wall / 2, 0.0095, hh, th, machine_physics);
  }
  // The floor is a thin box: MuJoCo 2.2's cylinder-cylinder contacts let the pod sink a few mm.
  xml << absl::StrFormat(
      "<geom name=\"coffee_holder_floor\" type=\"box\" pos=\"%.5f %.5f %.5f\" size=\"%.5f %.5f 0.0025\" rgba=\"0.6 "
      "0.6 0.65 1\" %s/>\n",
      cx, cy, kCoffeeHolderFloorTop_m - 0.0025, r_in + wall, r_in + wall, machine_physics);
  xml << "<site name=\"coffee_holder_site\" pos=\"0 0.1061 0.174\" size=\"0.003\" group=\"3\"/>\n";
  // Lid on a hinge about x at the body's front-top edge.
  xml << absl::StrFormat("<body name=\"coffee_lid\" pos=\"%.5f %.5f %.5f\">\n", kCoffeeHingePos_m[0],
                         kCoffeeHingePos_m[1], kCoffeeHingePos_m[2]);
  xml << "<joint name=\"coffee_lid_hinge\" type=\"hinge\" axis=\"1 0 0\" range=\"0 2.0944\" limited=\"true\" "
         "damping=\"0.005\"/>\n";
  xml << Box("coffee_lid_geom", 0, 0.044, 0, 0.034, 0.044, 0.0095, "0.35 0.35 0.45 1", machine_physics);
  xml << "</body>\n</body>\n";
  // The pod: a visual cylinder that carries the mass, and a 12-sided prism of six boxes for
  // contacts (MuJoCo 2.2's cylinder contacts with boxes penetrate by millimetres, so the pod
  // slipped out of the fingers and sank into the holder floor).
  xml << "<body name=\"coffee_pod\" pos=\"0 0 1\"><freejoint name=\"coffee_pod_joint\"/>\n";
  xml << absl::StrFormat(
      "<geom name=\"coffee_pod_geom\" type=\"cylinder\" size=\"%.4f %.4f\" rgba=\"0.8 0.55 0.2 1\" density=\"100\" "
      "contype=\"0\" conaffinity=\"0\"/>\n",
      kCoffeePodRadius_m, kCoffeePodHalfHeight_m);
  const double pod_r_in = kCoffeePodRadius_m * std::cos(M_PI / 12), half_edge = kCoffeePodRadius_m * std::sin(M_PI / 12);
  for (int k = 0; k < 6; ++k) {
    xml << absl::StrFormat(
        "<geom name=\"coffee_pod_col%d\" type=\"box\" size=\"%.5f %.5f %.5f\" euler=\"0 0 %.5f\" rgba=\"0.8 0.55 0.2 "
        "0\" group=\"3\" density=\"0\" friction=\"1 0.005 0.0001\" solref=\"0.02 1\" solimp=\"0.9 0.95 0.001\" "
        "condim=\"4\" contype=\"1\" conaffinity=\"3\"/>\n",
        k, pod_r_in, half_edge, kCoffeePodHalfHeight_m, k * M_PI / 6);
  }
  xml << "</body>\n";
  return xml.str();
}

std::string ThreadingXml() {
  std::ostringstream xml;
  xml << "<body name=\"needle\" pos=\"0 0 1\"><freejoint name=\"needle_joint\"/>\n";
  xml << Box("needle_handle", 0, 0, 0, 0.02, 0.02, 0.02, "0.8 0.2 0.2 1",
             "density=\"100\" friction=\"1 0.005 0.0001\" condim=\"4\" contype=\"1\" conaffinity=\"3\"");
  xml << Box("needle_shaft", kNeedleShaftCenter_m[0], kNeedleShaftCenter_m[1], kNeedleShaftCenter_m[2], 0.005,
             kNeedleShaftHalfLength_m, 0.005, "0.7 0.7 0.7 1",
             "density=\"100\" friction=\"0.3 0.005 0.0001\" condim=\"4\" contype=\"1\" conaffinity=\"3\"");
  xml << "</body>\n";
  xml << "<body name=\"tripod\" pos=\"0 0 0\"><freejoint name=\"tripod_joint\"/>\n";
  // Three legs tilted 30 degrees outwards, meeting at a hub.
  const std::string phys = "density=\"1000\" " + std::string(kObjectPhysics);
  for (int k = 0; k < 3; ++k) {
    const double th = 2 * M_PI * k / 3 + M_PI / 6;
    const double top_z = 0.062, reach = 2 * 0.03 * std::sin(M_PI / 6), drop = 2 * 0.03 * std::cos(M_PI / 6);
    xml << absl::StrFormat(
        "<geom type=\"capsule\" fromto=\"0 0 %.4f %.4f %.4f %.4f\" size=\"0.01\" rgba=\"0.2 0.4 0.8 1\" %s/>\n", top_z,
        reach * std::cos(th), reach * std::sin(th), top_z - drop, phys);
  }
  const double rz = kTripodRingCenter_m[2];
  xml << Box("tripod_post", 0, 0, (0.062 + rz - 0.012) / 2, 0.006, 0.006, (rz - 0.012 - 0.062) / 2 + 0.004,
             "0.2 0.4 0.8 1", phys);
  // Square ring: a 6 x 6 grid of small boxes in the y-z plane with the centre 4 x 4 removed.
  int n = 0;
  for (int iy = 0; iy < 6; ++iy) {
    for (int iz = 0; iz < 6; ++iz) {
      if (iy >= 1 && iy <= 4 && iz >= 1 && iz <= 4) continue;
      xml << Box(absl::StrFormat("tripod_ring%d", n++), 0, -0.010 + 0.004 * iy, rz - 0.010 + 0.004 * iz, 0.005, 0.002,
                 0.002, "0.9 0.8 0.2 1", "density=\"1000\" friction=\"0.3 0.005 0.0001\" condim=\"4\" contype=\"1\" conaffinity=\"3\"");
    }
  }
  xml << "</body>\n";
  return xml.str();
}

std::string ThreePieceXml() {
  std::ostringstream xml;
  const std::string phys = kObjectPhysics;
  xml << "<body name=\"base\" pos=\"0 0 1\"><freejoint name=\"base_joint\"/>\n";
  for (int i = -2; i <= 2; ++i)
    for (int j = -2; j <= 2; ++j) {
      if (std::abs(i) <= 1 && std::abs(j) <= 1) continue;
      xml << Box(absl::StrFormat("base_%d_%d", i + 2, j + 2), 0.038 * i, 0.038 * j, 0, 0.019, 0.019, 0.019,
                 "0.5 0.5 0.5 1", "density=\"10000\" " + phys);
    }
  xml << "</body>\n";
  // Piece 1, the T-shaped block: a 3 x 3 plate and a ridge along local y, two cells tall.
  xml << "<body name=\"piece_1\" pos=\"0 0 1\"><freejoint name=\"piece_1_joint\"/>\n";
  for (int i = -1; i <= 1; ++i)
    for (int j = -1; j <= 1; ++j)
      xml << Box(absl::StrFormat("piece_1_p%d_%d", i + 1, j + 1), 0.034 * i, 0.034 * j, 0, 0.017, 0.017, 0.017,
                 "0.8 0.3 0.3 1", "density=\"1000\" " + phys);
  for (int j = -1; j <= 1; ++j)
    for (int k = 1; k <= 2; ++k)
      xml << Box(absl::StrFormat("piece_1_r%d_%d", j + 1, k), 0, 0.034 * j, 0.034 * k, 0.017, 0.017, 0.017,
                 "0.8 0.3 0.3 1", "density=\"1000\" " + phys);
  xml << "</body>\n";
  // Piece 2, the U-shaped block: rows at y = +-0.04 in the lower two layers (slot along local x),
  // a full third layer and one cube on top.
  xml << "<body name=\"piece_2\" pos=\"0 0 1\"><freejoint name=\"piece_2_joint\"/>\n";
  for (int k = -1; k <= 1; ++k)
    for (int i = -1; i <= 1; ++i)
      for (int j = -1; j <= 1; ++j) {
        if (k <= 0 && j == 0) continue;
        xml << Box(absl::StrFormat("piece_2_%d_%d_%d", i + 1, j + 1, k + 1), 0.04 * i, 0.04 * j, 0.04 * k, 0.02, 0.02,
                   0.02, "0.3 0.5 0.8 1", "density=\"1000\" " + phys);
      }
  xml << Box("piece_2_top", 0, 0, 0.08, 0.02, 0.02, 0.02, "0.3 0.5 0.8 1", "density=\"1000\" " + phys);
  xml << "</body>\n";
  return xml.str();
}

}  // namespace

std::string RobotOnlyXml() {
  return "<mujoco model=\"flare_robot\">\n<compiler angle=\"radian\" inertiafromgeom=\"true\"/>\n<worldbody>\n" +
         PandaXml() + "</worldbody>\n</mujoco>\n";
}

BuiltModel BuildModel(const TaskSpec& spec) {
  BuiltModel out;
  std::ostringstream xml;
  xml << "<mujoco model=\"flare_" << spec.id << "\">\n";
  xml << "<compiler angle=\"radian\" inertiafromgeom=\"true\"/>\n";
  xml << "<option timestep=\"0.002\" impratio=\"20\" cone=\"elliptic\" integrator=\"Euler\"/>\n";
  // MuJoCo 2.2 sizes its data for njmax constraint rows up front (one buffer is njmax x njmax),
  // so a generous limit costs every Env::Create: 5000 took 1-2 s and 200 MB here. Each limit
  // is about twice the most an expert demo of that kind reached (assembly: 268 contacts, 1072
  // rows; coffee: 86, 345); Env::PhysicsOverflows reports a scene that runs out of room.
  const bool assembly = spec.kind == TaskKind::kThreePieceAssembly;
  xml << absl::StrFormat("<size nconmax=\"%d\" njmax=\"%d\"/>\n", assembly ? 600 : 250, assembly ? 2500 : 1000);
  xml << "<visual><global offwidth=\"640\" offheight=\"480\"/><quality shadowsize=\"0\"/></visual>\n";
  xml << "<worldbody>\n";
  xml << "<light pos=\"0 0 3\" dir=\"0 0 -1\" diffuse=\"0.8 0.8 0.8\"/>\n";
  xml << "<light pos=\"1 1 2.5\" dir=\"-0.4 -0.4 -1\" diffuse=\"0.3 0.3 0.3\"/>\n";
  xml << "<geom name=\"floor\" type=\"plane\" size=\"3 3 0.1\" rgba=\"0.45 0.45 0.42 1\" contype=\"1\" "
         "conaffinity=\"3\"/>\n";
  xml << "<body name=\"table\" pos=\"0 0 0.775\">\n";
  // The table top collides as a plane: MuJoCo 2.2's box-box test produces spurious deep contacts
  // for large boxes resting face down (the coffee machine was thrown off), and cylinders sink into
  // boxes; plane contacts are exact. The box stays as the visual (see docs/deviations.md).
  xml << "<geom name=\"table_top\" type=\"plane\" pos=\"0 0 0.025\" size=\"0.4 0.4 0.01\" rgba=\"0.75 0.62 0.45 "
         "1\" friction=\"1 0.005 0.0001\" contype=\"1\" conaffinity=\"3\"/>\n";
  xml << "<geom name=\"table_visual\" type=\"box\" size=\"0.4 0.4 0.0249\" rgba=\"0.75 0.62 0.45 1\" contype=\"0\" "
         "conaffinity=\"0\"/>\n";
  for (int sx : {-1, 1})
    for (int sy : {-1, 1})
      xml << absl::StrFormat(
          "<geom type=\"cylinder\" pos=\"%.2f %.2f -0.4\" size=\"0.02 0.375\" rgba=\"0.5 0.4 0.3 1\" contype=\"0\" "
          "conaffinity=\"0\"/>\n",
          0.35 * sx, 0.35 * sy);
  xml << "</body>\n";
  // Front camera looking at the workspace from +x; further back for the D1 stack variants.
  const double s = spec.agentview_distance_scale;
  const double tx = -0.05, tz = kTableTop_m + 0.05;  // the point it looks at
  const double ex = tx + 0.75 * s, ez = tz + 0.55 * s;
  const double n = std::hypot(ex - tx, ez - tz);
  const double fx = (tx - ex) / n, fz = (tz - ez) / n;  // forward, in the x-z plane
  xml << absl::StrFormat(
      "<camera name=\"agentview\" pos=\"%.4f 0 %.4f\" xyaxes=\"0 1 0 %.5f 0 %.5f\" fovy=\"45\"/>\n", ex, ez, fz,
      -fx);
  xml << PandaXml();
  switch (spec.kind) {
    case TaskKind::kStack:
      xml << Cube("cubeA", 0.02, "0.85 0.15 0.15 1") << Cube("cubeB", 0.025, "0.15 0.75 0.2 1");
      out.objects = {CubeInfo("cubeA", 0.02), CubeInfo("cubeB", 0.025)};
      break;
    case TaskKind::kStackThree:
      xml << Cube("cubeA", 0.02, "0.85 0.15 0.15 1") << Cube("cubeB", 0.025, "0.15 0.75 0.2 1")
          << Cube("cubeC", 0.02, "0.15 0.3 0.9 1");
      out.objects = {CubeInfo("cubeA", 0.02), CubeInfo("cubeB", 0.025), CubeInfo("cubeC", 0.02)};
      break;
    case TaskKind::kCoffee:
      xml << CoffeeXml();
      out.objects = {{"coffee_machine", 0.13, 0.0}, {"coffee_pod", kCoffeePodRadius_m, kCoffeePodHalfHeight_m, ObjectInfo::Symmetry::kEndsAlike}};
      break;
    case TaskKind::kThreading:
      xml << ThreadingXml();
      out.objects = {{"tripod", 0.06, 0.0}, {"needle", 0.03, 0.02}};
      break;
    case TaskKind::kThreePieceAssembly:
      xml << ThreePieceXml();
      out.objects = {{"base", 0.095 * M_SQRT2, 0.019}, {"piece_1", 0.051 * M_SQRT2, 0.017},
                     {"piece_2", 0.06 * M_SQRT2, 0.06}};
      break;
  }
  xml << "</worldbody>\n";
  xml << Actuators();
  xml << "</mujoco>\n";
  out.xml = xml.str();
  return out;
}

absl::StatusOr<std::string> WithSizeElement(std::string xml, std::string_view size_xml) {
  const size_t at = xml.find("<size ");
  const size_t end = at == std::string::npos ? at : xml.find("/>", at);
  if (end == std::string::npos) return absl::NotFoundError("the model has no <size .../> element");
  xml.replace(at, end + 2 - at, size_xml);
  return xml;
}

}  // namespace flare::sim
