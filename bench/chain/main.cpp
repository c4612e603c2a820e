// bench/bench_chain.py's program: chain.hpp's ABA + g(q) against pinocchio::aba and
// computeGeneralizedGravity on the bundled arms' models, in one process (no Python between
// the calls): the worst relative difference over 200 random states, and µs per call over
// 200 000 calls on 64 states, three times. Built with the engine's flags (setup.py).
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include "model.hpp"
#include "chain.hpp"
#include <chrono>
#include <cstdio>
#include <random>
using namespace kuka;
#include "arms.inc"  // written by bench/bench_chain.py: make_<arm>() per arm, from kuka_core.robot

template <class F> double timeit(F f, int N) {
  auto t0 = std::chrono::steady_clock::now();
  for (int i = 0; i < N; ++i) f(i);
  auto t1 = std::chrono::steady_clock::now();
  return std::chrono::duration<double, std::micro>(t1 - t0).count() / N;
}

static void check(const char *name, Model model) {
  Data data(model);
  ChainDynamics ch;
  if (!ChainDynamics::accepts(model)) { printf("%s not accepted\n", name); return; }
  ch.init(model);
  std::mt19937 rng(1);
  std::uniform_real_distribution<double> U(-2, 2);
  double worst = 0, worstg = 0;
  int n = model.nv;
  for (int t = 0; t < 200; ++t) {
    Vec q(n), dq(n), tau(n), g(n), ddq(n);
    for (int j = 0; j < n; ++j) { q[j] = U(rng) * 1.5; dq[j] = U(rng) * 2; tau[j] = U(rng) * 30; }
    ch.begin(model, q.data(), dq.data(), g.data());
    ch.finish(model, tau.data(), ddq.data());
    Vec ref = pin::aba(model, data, q, dq, tau);
    Vec gref = pin::computeGeneralizedGravity(model, data, q);
    worst = std::max(worst, (ddq - ref).norm() / ref.norm());
    worstg = std::max(worstg, (g - gref).norm() / gref.norm());
  }
  printf("%s: ddq rel err %.2e, g rel err %.2e\n", name, worst, worstg);
  // timing
  const int N = 200000;
  std::vector<Vec> qs, dqs, taus;
  for (int t = 0; t < 64; ++t) {
    Vec q(n), dq(n), tau(n);
    for (int j = 0; j < n; ++j) { q[j] = U(rng); dq[j] = U(rng); tau[j] = U(rng) * 30; }
    qs.push_back(q); dqs.push_back(dq); taus.push_back(tau);
  }
  Vec g(n), ddq(n), acc = Vec::Zero(n);
  for (int rep = 0; rep < 3; ++rep) {
    double tp = timeit([&](int i) { acc += pin::aba(model, data, qs[i & 63], dqs[i & 63], taus[i & 63]); }, N);
    double tpg = timeit([&](int i) { acc += pin::computeGeneralizedGravity(model, data, qs[i & 63]); }, N);
    double tc = timeit([&](int i) { ch.begin(model, qs[i & 63].data(), dqs[i & 63].data(), g.data()); ch.finish(model, taus[i & 63].data(), ddq.data()); acc += ddq + g; }, N);
    printf("  pin aba %.3f us, pin g %.3f us, chain aba+g %.3f us\n", tp, tpg, tc);
  }
  printf("  (checksum %g: keeps the compiler from dropping the calls)\n", acc.sum());
}

int main() {
  ARMS  // (arms.inc: one check(name, make_<arm>()) per arm)
}
