// Status propagation helpers shared by every core library.
#pragma once

#include "absl/status/status.h"
#include "absl/status/statusor.h"

#define FLARE_CONCAT_INNER(a, b) a##b
#define FLARE_CONCAT(a, b) FLARE_CONCAT_INNER(a, b)

// Returns from the enclosing function when `expr` yields a non-OK status.
#define RETURN_IF_ERROR(expr)                         \
  do {                                                \
    ::absl::Status flare_status_ = (expr);            \
    if (!flare_status_.ok()) return flare_status_;    \
  } while (0)

#define ASSIGN_OR_RETURN_IMPL(tmp, lhs, expr) \
  auto tmp = (expr);                          \
  if (!tmp.ok()) return tmp.status();         \
  lhs = std::move(tmp).value()

// `ASSIGN_OR_RETURN(auto x, MakeX());` binds the value or returns the error.
#define ASSIGN_OR_RETURN(lhs, expr) \
  ASSIGN_OR_RETURN_IMPL(FLARE_CONCAT(flare_statusor_, __LINE__), lhs, expr)
