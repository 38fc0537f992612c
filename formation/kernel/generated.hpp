// A library of generated straight-line dynamics for one model (formation/codegen: its C ABI),
// loaded with dlopen and shared by every copy of the model; closed with the last one.
#pragma once

#include <dlfcn.h>

#include <stdexcept>
#include <string>

namespace formation {

struct Generated {
  using Rnea = void (*)(const double *, const double *, const double *, double *);
  using Polarised = void (*)(const double *, const double *, const double *, const double *, double *);
  using Frame = int (*)(int, const double *, const double *, double *, double *, double *);
  using FramePose = int (*)(int, const double *, const double *, double *, double *, double *, double *);
  using Integrate = void (*)(int, int, double, const double *, const double *, const double *, double *, double *);
  static constexpr int kAbiVersion = 4;  // formation.codegen.build.ABI_VERSION
  void *handle = nullptr;
  Rnea rnea = nullptr, aba = nullptr;
  Polarised polarised = nullptr;
  Frame frame = nullptr;
  FramePose frame_pose = nullptr;
  Integrate integrate = nullptr;  // (null for a model with a root: the loop steps it on its group)
  // four robots per call, lane-minor arrays (formation/codegen/lanes.py); lanes = 4 when this CPU runs them, else 0
  Polarised polarised4 = nullptr;
  Integrate integrate4 = nullptr;
  int lanes = 0, nv = 0, nq = 0, nframes = 0;

  // The library at `path`, its ABI version checked and every symbol of the ABI found.
  explicit Generated(const std::string &path) {
    handle = dlopen(path.c_str(), RTLD_NOW | RTLD_LOCAL);
    if (handle == nullptr) throw std::invalid_argument(std::string("generated dynamics: ") + dlerror());
    try {
      load();
    } catch (...) {  // (the destructor does not run for a constructor that throws)
      dlclose(handle);
      throw;
    }
  }
  ~Generated() {
    if (handle != nullptr) dlclose(handle);
  }
  Generated(const Generated &) = delete;
  Generated &operator=(const Generated &) = delete;

 private:
  void load() {
    const int version = symbol<int (*)()>("formation_abi_version")();
    if (version != kAbiVersion)
      throw std::invalid_argument("generated dynamics: ABI version " + std::to_string(version) + ", expected " +
                                  std::to_string(kAbiVersion));
    nv = symbol<int (*)()>("formation_nv")();
    nq = symbol<int (*)()>("formation_nq")();
    nframes = symbol<int (*)()>("formation_nframes")();
    rnea = symbol<Rnea>("formation_rnea");
    aba = symbol<Rnea>("formation_aba");
    polarised = symbol<Polarised>("formation_rnea_polarised");
    frame = symbol<Frame>("formation_frame");
    frame_pose = symbol<FramePose>("formation_frame_pose");
    lanes = symbol<int (*)()>("formation_lanes")();
    if (nq != nv) return;  // a root: no plant step, no lanes (formation.codegen's ABI)
    integrate = symbol<Integrate>("formation_integrate");
    polarised4 = symbol<Polarised>("formation_rnea_polarised_4");
    integrate4 = symbol<Integrate>("formation_integrate_4");
  }
  template <typename F>
  F symbol(const char *name) {
    void *address = dlsym(handle, name);
    if (address == nullptr) throw std::invalid_argument(std::string("generated dynamics: no symbol ") + name);
    return reinterpret_cast<F>(address);
  }
};

}  // namespace formation
