// Developer tool for tuning the scripted experts: runs N seeds of a task and prints each failure
// with the final object poses and the OOD predicates that hold; VERBOSE 1 prints every phase
// change, 2 every step; OBJ=1 adds object poses at phase changes, DUMP=1 the contacts.
//   flare_expert_probe TASK N [VERBOSE] [FIRST_SEED]
#include <cstdio>
#include <cstdlib>
#include "core/sim/env.h"
#include "core/sim/expert.h"
#include <mujoco/mujoco.h>
#include <cstring>
#include <cmath>
void Dump(flare::sim::Env& e){ static mjModel* m=nullptr; if(!m){FILE*f=fopen("/tmp/tune/m2.xml","w");fputs(e.model_xml().c_str(),f);fclose(f);char err[500];m=mj_loadXML("/tmp/tune/m2.xml",0,err,500);} mjData* d=mj_makeData(m); auto st=e.GetFlatState(); d->time=st[0]; memcpy(d->qpos,st.data()+1,m->nq*8); memcpy(d->qvel,st.data()+1+m->nq,m->nv*8); mj_forward(m,d); for(int i=0;i<d->ncon;i++){auto&c=d->contact[i]; int b1=m->geom_bodyid[c.geom1], b2=m->geom_bodyid[c.geom2]; printf("     contact %s/%s - %s/%s %.4f\n", mj_id2name(m,mjOBJ_BODY,b1), mj_id2name(m,mjOBJ_GEOM,c.geom1)?mj_id2name(m,mjOBJ_GEOM,c.geom1):"", mj_id2name(m,mjOBJ_BODY,b2), mj_id2name(m,mjOBJ_GEOM,c.geom2)?mj_id2name(m,mjOBJ_GEOM,c.geom2):"", c.dist);} mj_deleteData(d);}
using namespace flare::sim;
int main(int argc, char** argv) {
  if (argc < 3) { fprintf(stderr, "usage: flare_expert_probe TASK N [VERBOSE] [FIRST_SEED]\n"); return 2; }
  std::string task = argv[1]; int n = atoi(argv[2]); int verbose = argc > 3 ? atoi(argv[3]) : 0; int s0 = argc>4?atoi(argv[4]):0;
  auto spec = LoadTaskSpec(DefaultTaskConfigDir(), task);
  if (!spec.ok()) { printf("%s\n", spec.status().ToString().c_str()); return 1; }
  auto env = Env::Create(*spec);
  if (!env.ok()) { printf("%s\n", env.status().ToString().c_str()); return 1; }
  int ok = 0;
  for (int s = s0; s < s0+n; ++s) {
    (*env)->Reset(s);
    auto ex = ScriptedExpert::Create(*spec, s);
    int t = 0; bool succ = false; std::string last;
    for (; t < spec->horizon_steps; ++t) {
      auto a = (*ex)->Act(**env);
      if (verbose > 1 || (verbose && (*ex)->PhaseName() != last) || (getenv("DUMPT") && t == atoi(getenv("DUMPT")))) {
        auto e = (*env)->EefPose_W();
        { Eigen::Vector3d ex = e.q * Eigen::Vector3d::UnitX(), ey = e.q * Eigen::Vector3d::UnitY(); printf("  yawx=%.1f yawy=%.1f", std::atan2(ex.y(), ex.x())*57.3, std::atan2(ey.y(), ey.x())*57.3); }
        printf("  t=%d phase=%s eef=(%.3f %.3f %.3f) a=(%.2f %.2f %.2f | %.2f %.2f %.2f | %.0f) open=%.3f\n", t, (*ex)->PhaseName().c_str(), e.p.x(), e.p.y(), e.p.z(), a[0],a[1],a[2],a[3],a[4],a[5],a[6], (*env)->GripperOpening_m());
        if (getenv("OBJ")) { for (auto& o : (*env)->ObjectNames()) { auto p = (*env)->ObjectPose_W(o); printf("      %s=(%.4f %.4f %.4f | %.4f %.4f %.4f %.4f)", o.c_str(), p.p.x(), p.p.y(), p.p.z(), p.q.w(), p.q.x(), p.q.y(), p.q.z()); } printf("\n"); }
        last = (*ex)->PhaseName();
        if (getenv("DUMP") || getenv("DUMPT")) Dump(**env);
      }
      auto r = (*env)->Step(a);
      if (!r.ok()) { printf("%s\n", r.status().ToString().c_str()); return 1; }
      if (r->success) { succ = true; break; }
    }
    ok += succ;
    if (verbose || !succ) { printf("seed %d: %s steps=%d phase=%s", s, succ ? "OK" : "FAIL", t, (*ex)->PhaseName().c_str());
      for (auto& o : (*env)->ObjectNames()) { auto p = (*env)->ObjectPose_W(o); printf(" %s=(%.3f %.3f %.3f)", o.c_str(), p.p.x(), p.p.y(), p.p.z()); }
      for (auto& [k,v] : (*env)->OodPredicates()) if (v) printf(" OOD:%s", k.c_str());
      printf("\n"); }
  }
  printf("%s: %d/%d\n", task.c_str(), ok, n);
}
