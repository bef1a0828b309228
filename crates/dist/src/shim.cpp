// A C interface over libtorch's c10d: a TCPStore rendezvous and a gloo process group, with the
// collectives data-parallel training needs. Every entry point catches C++ exceptions and hands
// the message back through `err` (malloc'd; freed by fd_dist_free_error), so no exception ever
// crosses into Rust.

#include <torch/csrc/distributed/c10d/PrefixStore.hpp>
#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>

#include <chrono>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <string>
#include <thread>
#include <vector>

struct fd_dist_group {
  c10::intrusive_ptr<c10d::Store> store;
  c10::intrusive_ptr<c10d::Backend> backend;
  std::chrono::milliseconds timeout;
};

namespace {

char* copy_message(const std::string& message) {
  char* out = static_cast<char*>(std::malloc(message.size() + 1));
  if (out != nullptr) {
    std::memcpy(out, message.c_str(), message.size() + 1);
  }
  return out;
}

// Runs `body`, turning any exception into a message in `*err`; 0 on success, 1 on failure.
template <class F>
int guarded(char** err, F&& body) {
  try {
    body();
    return 0;
  } catch (const c10::Error& e) {
    // c10's what() appends a C++ backtrace that means nothing to a user.
    *err = copy_message(e.what_without_backtrace());
  } catch (const std::exception& e) {
    *err = copy_message(e.what());
  } catch (...) {
    *err = copy_message("unknown C++ exception");
  }
  return 1;
}

c10d::ReduceOp reduce_op(int op) {
  switch (op) {
    case 1:
      return c10d::ReduceOp::MAX;
    case 2:
      return c10d::ReduceOp::MIN;
    default:
      return c10d::ReduceOp::SUM;
  }
}

void wait(const c10::intrusive_ptr<c10d::Work>& work, std::chrono::milliseconds timeout) {
  if (!work->wait(timeout)) {
    throw std::runtime_error("the collective did not complete");
  }
}

}  // namespace

extern "C" {

// Rendezvous through a TCPStore at host:port and build a gloo group of `world_size` ranks.
// `is_server`: this process hosts the store (rank 0, unless an agent such as torchrun hosts it).
// `prefix`: keys are namespaced under it (empty: none). `interfaces`: comma-separated network
// interfaces for gloo's transport (empty: the one the host name resolves to).
fd_dist_group* fd_dist_new_gloo(const char* host, uint16_t port, int rank, int world_size,
                                int is_server, const char* prefix, const char* interfaces,
                                int64_t timeout_ms, char** err) {
  fd_dist_group* group = nullptr;
  guarded(err, [&] {
    const std::chrono::milliseconds timeout(timeout_ms);
    c10d::TCPStoreOptions store_options;
    store_options.port = port;
    store_options.isServer = is_server != 0;
    store_options.numWorkers = static_cast<std::size_t>(world_size);
    store_options.waitWorkers = false;
    store_options.timeout = timeout;
    c10::intrusive_ptr<c10d::Store> store =
        c10::make_intrusive<c10d::TCPStore>(std::string(host), store_options);
    if (prefix != nullptr && prefix[0] != '\0') {
      store = c10::make_intrusive<c10d::PrefixStore>(std::string(prefix), store);
    }
    auto options = c10d::ProcessGroupGloo::Options::create(timeout);
    std::string names = interfaces != nullptr ? interfaces : "";
    if (names.empty()) {
      options->devices.push_back(c10d::ProcessGroupGloo::createDefaultDevice());
    } else {
      std::size_t start = 0;
      while (start <= names.size()) {
        std::size_t end = names.find(',', start);
        if (end == std::string::npos) end = names.size();
        if (end > start) {
          options->devices.push_back(
              c10d::ProcessGroupGloo::createDeviceForInterface(names.substr(start, end - start)));
        }
        start = end + 1;
      }
    }
    auto backend = c10::make_intrusive<c10d::ProcessGroupGloo>(store, rank, world_size, options);
    group = new fd_dist_group{store, backend, timeout};
  });
  return group;
}

void fd_dist_free(fd_dist_group* group) { delete group; }

void fd_dist_free_error(char* err) { std::free(err); }

// In place over every rank: op 0 sum, 1 max, 2 min.
int fd_dist_all_reduce(fd_dist_group* group, at::Tensor* tensor, int op, char** err) {
  return guarded(err, [&] {
    std::vector<at::Tensor> tensors{*tensor};
    c10d::AllreduceOptions options;
    options.reduceOp = reduce_op(op);
    options.timeout = group->timeout;
    wait(group->backend->allreduce(tensors, options), group->timeout);
  });
}

// Rank `root`'s values into `tensor` on every rank.
int fd_dist_broadcast(fd_dist_group* group, at::Tensor* tensor, int root, char** err) {
  return guarded(err, [&] {
    std::vector<at::Tensor> tensors{*tensor};
    c10d::BroadcastOptions options;
    options.rootRank = root;
    options.rootTensor = 0;
    options.timeout = group->timeout;
    wait(group->backend->broadcast(tensors, options), group->timeout);
  });
}

// Every rank's `input` into row r of `output` (shape [world_size, ...input]).
int fd_dist_all_gather(fd_dist_group* group, at::Tensor* input, at::Tensor* output, char** err) {
  return guarded(err, [&] {
    std::vector<at::Tensor> inputs{*input};
    std::vector<std::vector<at::Tensor>> outputs(1);
    const int64_t world = output->size(0);
    for (int64_t r = 0; r < world; ++r) {
      outputs[0].push_back(output->select(0, r));
    }
    c10d::AllgatherOptions options;
    options.timeout = group->timeout;
    wait(group->backend->allgather(outputs, inputs, options), group->timeout);
  });
}

int fd_dist_barrier(fd_dist_group* group, char** err) {
  return guarded(err, [&] {
    c10d::BarrierOptions options;
    options.timeout = group->timeout;
    wait(group->backend->barrier(options), group->timeout);
  });
}

// After a failed collective: says which ranks did not report a failure of their own within
// `wait_ms` (those stopped or hung). Sets missing[r] = 1 for them; 1 with `err` set when the
// store itself is gone (its host died).
int fd_dist_missing_peers(fd_dist_group* group, int rank, int world_size, int64_t wait_ms,
                          uint8_t* missing, char** err) {
  return guarded(err, [&] {
    const std::chrono::milliseconds wait(wait_ms);
    group->store->setTimeout(wait);
    const std::string tag = "fd_failed/";
    const std::string mine = tag + std::to_string(rank);
    group->store->set(mine, std::vector<uint8_t>{1});
    const auto deadline = std::chrono::steady_clock::now() + wait;
    for (;;) {
      bool all = true;
      for (int r = 0; r < world_size; ++r) {
        missing[r] = group->store->check({tag + std::to_string(r)}) ? 0 : 1;
        all = all && missing[r] == 0;
      }
      if (all || std::chrono::steady_clock::now() >= deadline) break;
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
  });
}

}  // extern "C"
