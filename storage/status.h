// Status and Result<T>: how every fallible call across a module boundary reports failure.
// Exceptions never cross a module boundary; third-party error codes (MDB_*, zstd, EGL/GL)
// are turned into a Status in exactly one place each.
#pragma once

#include <cassert>
#include <string>
#include <utility>
#include <variant>

namespace voltree {

class [[nodiscard]] Status {
 public:
  // Do not reorder: codes are reported in JSON and exit codes.
  enum class Code { kOk = 0, kInvalidArgument, kNotFound, kCorruption, kIoError, kUnsupported,
                    kResourceExhausted, kInternal, kUnavailable };

  Status() = default;
  static Status Ok() { return Status(); }
  static Status InvalidArgument(std::string m) { return Status(Code::kInvalidArgument, std::move(m)); }
  static Status NotFound(std::string m) { return Status(Code::kNotFound, std::move(m)); }
  static Status Corruption(std::string m) { return Status(Code::kCorruption, std::move(m)); }
  static Status IoError(std::string m) { return Status(Code::kIoError, std::move(m)); }
  static Status Unsupported(std::string m) { return Status(Code::kUnsupported, std::move(m)); }
  static Status ResourceExhausted(std::string m) { return Status(Code::kResourceExhausted, std::move(m)); }
  static Status Internal(std::string m) { return Status(Code::kInternal, std::move(m)); }
  static Status Unavailable(std::string m) { return Status(Code::kUnavailable, std::move(m)); }

  bool ok() const { return code_ == Code::kOk; }
  bool IsNotFound() const { return code_ == Code::kNotFound; }
  bool IsCorruption() const { return code_ == Code::kCorruption; }
  bool IsInvalidArgument() const { return code_ == Code::kInvalidArgument; }
  bool IsUnsupported() const { return code_ == Code::kUnsupported; }
  Code code() const { return code_; }
  const std::string& message() const { return message_; }
  // "corruption: node 3/17: checksum mismatch"
  std::string ToString() const;
  // Prepends context: "reading node 5: " + message.
  Status WithContext(const std::string& context) const {
    return ok() ? *this : Status(code_, context + ": " + message_);
  }

 private:
  Status(Code c, std::string m) : code_(c), message_(std::move(m)) {}
  Code code_ = Code::kOk;
  std::string message_;
};

// A value or the Status explaining why there is none.
template <typename T>
class [[nodiscard]] Result {
 public:
  Result(T value) : v_(std::move(value)) {}                 // NOLINT: implicit by design
  Result(Status status) : v_(std::move(status)) { assert(!std::get<Status>(v_).ok()); }  // NOLINT
  bool ok() const { return std::holds_alternative<T>(v_); }
  const Status& status() const {
    static const Status kOk;
    return ok() ? kOk : std::get<Status>(v_);
  }
  T& value() & { return std::get<T>(v_); }
  const T& value() const& { return std::get<T>(v_); }
  T&& value() && { return std::get<T>(std::move(v_)); }
  T& operator*() & { return value(); }
  const T& operator*() const& { return value(); }
  T* operator->() { return &value(); }
  const T* operator->() const { return &value(); }

 private:
  std::variant<T, Status> v_;
};

#define VOLTREE_CONCAT_INNER(a, b) a##b
#define VOLTREE_CONCAT(a, b) VOLTREE_CONCAT_INNER(a, b)
#define RETURN_IF_ERROR(expr)              \
  do {                                     \
    ::voltree::Status _st = (expr);        \
    if (!_st.ok()) return _st;             \
  } while (0)
#define ASSIGN_OR_RETURN_IMPL(tmp, lhs, expr) \
  auto tmp = (expr);                          \
  if (!tmp.ok()) return tmp.status();         \
  lhs = std::move(tmp).value()
#define ASSIGN_OR_RETURN(lhs, expr) ASSIGN_OR_RETURN_IMPL(VOLTREE_CONCAT(_res_, __LINE__), lhs, expr)

}  // namespace voltree
