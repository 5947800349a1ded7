#pragma once
/// \file Config.h
/// A checked view on an INI file: typed reads that fail loudly, `--set` overrides, and a
/// final check that every section and key of the file was read by some component.

#include <mrpt/config/CConfigFileMemory.h>

#include <map>
#include <memory>
#include <set>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

namespace dekf::core
{
/// Thrown for every configuration problem; the message names file, section, key and value.
class ConfigError : public std::runtime_error
{
   public:
    using std::runtime_error::runtime_error;
};

/// INI configuration with strict reading.
///
/// Every `get*()` call records the key as known and stores the value in effect (the file's or
/// the default), so `effective()` prints exactly what the components use. `checkAllUsed()`
/// throws on keys or sections that no component asked for.
class Config
{
   public:
    Config();

    /// Loads `path`, then applies overrides of the form `section.key=value`. A file with
    /// `[config] base = OTHER.ini` (relative to its own folder) is OTHER with this file's keys
    /// on top (bases may have bases, up to kMaxBaseDepth).
    static Config fromFile(const std::string& path, const std::vector<std::string>& overrides = {});
    static constexpr int kMaxBaseDepth = 8;
    /// Builds from INI text (tests, embedded defaults). `origin` is used in error messages.
    static Config fromText(const std::string& ini_text, const std::string& origin = "<text>",
                           const std::vector<std::string>& overrides = {});

    /// Applies one `section.key=value` override; throws ConfigError on a malformed one.
    void applyOverride(const std::string& assignment);
    void set(const std::string& section, const std::string& key, const std::string& value);

    const std::string& origin() const { return origin_; }

    bool hasSection(const std::string& section) const;
    bool hasKey(const std::string& section, const std::string& key) const;
    std::vector<std::string> sections() const;
    std::vector<std::string> keys(const std::string& section) const;

    std::string getString(const std::string& section, const std::string& key,
                          const std::string& def) const;
    std::string requireString(const std::string& section, const std::string& key) const;
    double getDouble(const std::string& section, const std::string& key, double def) const;
    int64_t getInt(const std::string& section, const std::string& key, int64_t def) const;
    bool getBool(const std::string& section, const std::string& key, bool def) const;
    /// A value that must be one of `allowed`.
    std::string getChoice(const std::string& section, const std::string& key,
                          const std::string& def, const std::vector<std::string>& allowed) const;
    /// Comma or space separated list of strings.
    std::vector<std::string> getList(const std::string& section, const std::string& key,
                                     const std::vector<std::string>& def) const;
    std::vector<double> getDoubleList(const std::string& section, const std::string& key,
                                      const std::vector<double>& def) const;

    /// Overloads so that the DEKF_LOAD macro can pick the right reader from the member type.
    void read(const std::string& s, const std::string& k, double& v) const
    {
        v = getDouble(s, k, v);
    }
    void read(const std::string& s, const std::string& k, float& v) const
    {
        v = static_cast<float>(getDouble(s, k, v));
    }
    void read(const std::string& s, const std::string& k, int& v) const
    {
        v = static_cast<int>(getInt(s, k, v));
    }
    void read(const std::string& s, const std::string& k, int64_t& v) const { v = getInt(s, k, v); }
    void read(const std::string& s, const std::string& k, uint64_t& v) const;
    void read(const std::string& s, const std::string& k, unsigned& v) const;
    void read(const std::string& s, const std::string& k, bool& v) const { v = getBool(s, k, v); }
    void read(const std::string& s, const std::string& k, std::string& v) const
    {
        v = getString(s, k, v);
    }

    /// Marks a whole section as consumed by a component that reads it by itself.
    void markSectionUsed(const std::string& section) const;
    /// Throws ConfigError naming the first section or key that nobody read.
    void checkAllUsed() const;

    /// The values in effect (read values and defaults), as INI text.
    std::string effective() const;

    /// Error helper: "<origin>: [section] key = 'value': why".
    [[noreturn]] void fail(const std::string& section, const std::string& key,
                           const std::string& why) const;

   private:
    static Config fromFileWithBase(const std::string& path, int depth);
    std::string rawValue(const std::string& section, const std::string& key) const;
    void remember(const std::string& section, const std::string& key, const std::string& v) const;

    std::string origin_;
    std::shared_ptr<mrpt::config::CConfigFileMemory> ini_;
    mutable std::map<std::string, std::map<std::string, std::string>> used_;
    mutable std::set<std::string> whole_sections_;
};

/// Levenshtein distance (insertions, deletions, substitutions) between two strings.
size_t editDistance(const std::string& a, const std::string& b);
/// The name of `known` nearest to `name` by edit distance when it is close enough to be a typo:
/// distance at most max(1, min(3, |name| / 4)); empty otherwise (ties: the first in `known`).
std::string suggestNearest(const std::string& name, const std::vector<std::string>& known);

/// Range checks in the style "section.key = value violates key > 0".
void checkPositive(const Config& c, const std::string& section, const std::string& key, double v);
void checkNonNegative(const Config& c, const std::string& section, const std::string& key,
                      double v);
void checkRange(const Config& c, const std::string& section, const std::string& key, double v,
                double lo, double hi);

}  // namespace dekf::core

/// Loads `params.member` from key "member" of `section` (MRPT_LOAD_CONFIG_VAR style).
#define DEKF_LOAD(cfg, section, params, member) (cfg).read((section), #member, (params).member)
