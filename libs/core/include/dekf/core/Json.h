#pragma once
/// \file Json.h
/// A small ordered JSON object writer for summary files (keys keep insertion order).

#include <string>
#include <utility>
#include <vector>

namespace dekf::core
{
class JsonObject
{
   public:
    JsonObject& set(const std::string& key, double v);
    JsonObject& set(const std::string& key, int64_t v);
    JsonObject& set(const std::string& key, size_t v) { return set(key, static_cast<int64_t>(v)); }
    JsonObject& set(const std::string& key, int v) { return set(key, static_cast<int64_t>(v)); }
    JsonObject& set(const std::string& key, bool v);
    JsonObject& set(const std::string& key, const std::string& v);
    JsonObject& set(const std::string& key, const char* v) { return set(key, std::string(v)); }
    JsonObject& set(const std::string& key, const JsonObject& v);
    /// An array of objects.
    JsonObject& set(const std::string& key, const std::vector<JsonObject>& v);
    JsonObject& setNull(const std::string& key);

    std::string dump(int indent = 2, int level = 0) const;

   private:
    std::vector<std::pair<std::string, std::string>> items_;  // key, encoded value
    std::vector<std::pair<std::string, JsonObject>> children_;
    std::vector<std::pair<std::string, std::vector<JsonObject>>> arrays_;
    std::vector<std::pair<std::string, int>> order_;  // key, 0 scalar, 1 child, 2 array
};

std::string jsonEscape(const std::string& s);

/// Writes `text` to `path` through a temporary file and a rename, so a reader never sees a
/// half-written file. Throws naming the path.
void writeFileAtomic(const std::string& path, const std::string& text);

/// FNV-1a (64 bits) of `text` as 16 hex digits: the identity of a run's inputs (--resume, the
/// Slurm merges). Not cryptographic.
std::string fnv1aHex(const std::string& text);

}  // namespace dekf::core
