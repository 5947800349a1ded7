#include <dekf/core/Config.h>
#include <mrpt/system/filesystem.h>
#include <mrpt/system/string_utils.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <fstream>

namespace dekf::core
{
namespace
{
std::string trim(const std::string& s)
{
    return mrpt::system::trim(s);
}

std::string joined(const std::vector<std::string>& v)
{
    std::string out;
    for (const auto& s : v) out += (out.empty() ? "" : ", ") + s;
    return out;
}

/// Reads INI text and rejects lines that are neither sections, assignments nor comments, which
/// MRPT's parser would silently skip.
void checkSyntax(const std::string& text, const std::string& origin)
{
    std::istringstream in(text);
    std::string line;
    int n = 0;
    while (std::getline(in, line))
    {
        ++n;
        const std::string t = trim(line);
        if (t.empty() || t[0] == ';' || t[0] == '#' || t.rfind("//", 0) == 0) continue;
        if (t[0] == '[')
        {
            if (t.back() != ']')
                throw ConfigError(origin + ":" + std::to_string(n) +
                                  ": malformed section header '" + t + "'");
            continue;
        }
        if (t.find('=') == std::string::npos)
            throw ConfigError(origin + ":" + std::to_string(n) + ": expected 'key = value', got '" +
                              t + "'");
    }
}
}  // namespace

Config::Config() : origin_("<empty>"), ini_(std::make_shared<mrpt::config::CConfigFileMemory>()) {}

Config Config::fromFile(const std::string& path, const std::vector<std::string>& overrides)
{
    Config c = fromFileWithBase(path, 0);
    for (const auto& o : overrides) c.applyOverride(o);
    return c;
}

Config Config::fromFileWithBase(const std::string& path, int depth)
{
    std::ifstream f(path);
    if (!f) throw ConfigError("cannot read config file '" + path + "'");
    std::stringstream ss;
    ss << f.rdbuf();
    Config own = fromText(ss.str(), path);
    if (!own.hasKey("config", "base")) return own;
    for (const auto& k : own.keys("config"))
        if (k != "base")
            throw ConfigError(path + ": unknown key [config] " + k + " = '" +
                              own.rawValue("config", k) + "' (keys of this section: base)");
    const std::string base = own.rawValue("config", "base");
    if (base.empty()) throw ConfigError(path + ": [config] base = '': expected a file name");
    if (depth >= kMaxBaseDepth)
        throw ConfigError(path + ": [config] base = '" + base + "': more than " +
                          std::to_string(kMaxBaseDepth) + " levels of base files (a cycle?)");
    const std::string dir = mrpt::system::extractFileDirectory(path);
    const std::string base_path =
        base.front() == '/' || dir.empty() ? base : dir + (dir.back() == '/' ? "" : "/") + base;
    Config c = fromFileWithBase(base_path, depth + 1);
    for (const auto& s : own.sections())
    {
        if (s == "config") continue;
        for (const auto& k : own.keys(s)) c.set(s, k, own.rawValue(s, k));
    }
    c.origin_ = path + " (base " + c.origin_ + ")";
    return c;
}

Config Config::fromText(const std::string& ini_text, const std::string& origin,
                        const std::vector<std::string>& overrides)
{
    checkSyntax(ini_text, origin);
    Config c;
    c.origin_ = origin;
    c.ini_->setContent(ini_text);
    for (const auto& o : overrides) c.applyOverride(o);
    return c;
}

void Config::applyOverride(const std::string& assignment)
{
    const auto eq = assignment.find('=');
    const auto dot = assignment.find('.');
    if (eq == std::string::npos || dot == std::string::npos || dot > eq || dot == 0 ||
        dot + 1 == eq)
        throw ConfigError("--set '" + assignment +
                          "': expected section.key=value (e.g. backend.policy=naive)");
    const std::string section = trim(assignment.substr(0, dot));
    const std::string key = trim(assignment.substr(dot + 1, eq - dot - 1));
    set(section, key, trim(assignment.substr(eq + 1)));
}

void Config::set(const std::string& section, const std::string& key, const std::string& value)
{
    ini_->write(section, key, value);
}

bool Config::hasSection(const std::string& section) const
{
    const auto s = sections();
    return std::find(s.begin(), s.end(), section) != s.end();
}

bool Config::hasKey(const std::string& section, const std::string& key) const
{
    return ini_->keyExists(section, key);
}

std::vector<std::string> Config::sections() const
{
    std::vector<std::string> s;
    ini_->getAllSections(s);
    return s;
}

std::vector<std::string> Config::keys(const std::string& section) const
{
    std::vector<std::string> k;
    ini_->getAllKeys(section, k);
    return k;
}

std::string Config::rawValue(const std::string& section, const std::string& key) const
{
    // CConfigFileMemory strips inline comments after "//"; also strip ";" and "#" comments.
    std::string v = ini_->read_string(section, key, "", false);
    for (const char* c : {" ;", " #", "\t;", "\t#"})
    {
        const auto p = v.find(c);
        if (p != std::string::npos) v = v.substr(0, p);
    }
    return trim(v);
}

void Config::remember(const std::string& section, const std::string& key,
                      const std::string& v) const
{
    used_[section][key] = v;
}

void Config::fail(const std::string& section, const std::string& key, const std::string& why) const
{
    const std::string v = hasKey(section, key) ? rawValue(section, key) : std::string("<unset>");
    throw ConfigError(origin_ + ": [" + section + "] " + key + " = '" + v + "': " + why);
}

std::string Config::getString(const std::string& section, const std::string& key,
                              const std::string& def) const
{
    const std::string v = hasKey(section, key) ? rawValue(section, key) : def;
    remember(section, key, v);
    return v;
}

std::string Config::requireString(const std::string& section, const std::string& key) const
{
    if (!hasKey(section, key))
        throw ConfigError(origin_ + ": [" + section + "] " + key + " is required but missing");
    return getString(section, key, "");
}

double Config::getDouble(const std::string& section, const std::string& key, double def) const
{
    if (!hasKey(section, key))
    {
        remember(section, key, mrpt::format("%.17g", def));
        return def;
    }
    const std::string s = rawValue(section, key);
    char* end = nullptr;
    errno = 0;
    const double v = std::strtod(s.c_str(), &end);
    if (s.empty() || end == s.c_str() || *end != '\0' || errno == ERANGE)
        fail(section, key, "not a number");
    if (!std::isfinite(v)) fail(section, key, "must be finite");
    remember(section, key, s);
    return v;
}

int64_t Config::getInt(const std::string& section, const std::string& key, int64_t def) const
{
    if (!hasKey(section, key))
    {
        remember(section, key, std::to_string(def));
        return def;
    }
    const std::string s = rawValue(section, key);
    char* end = nullptr;
    errno = 0;
    const long long v = std::strtoll(s.c_str(), &end, 10);
    if (s.empty() || end == s.c_str() || *end != '\0' || errno == ERANGE)
        fail(section, key, "not an integer");
    remember(section, key, s);
    return v;
}

void Config::read(const std::string& s, const std::string& k, uint64_t& v) const
{
    const int64_t x = getInt(s, k, static_cast<int64_t>(v));
    if (x < 0) fail(s, k, "must be >= 0");
    v = static_cast<uint64_t>(x);
}

void Config::read(const std::string& s, const std::string& k, unsigned& v) const
{
    const int64_t x = getInt(s, k, static_cast<int64_t>(v));
    if (x < 0) fail(s, k, "must be >= 0");
    v = static_cast<unsigned>(x);
}

bool Config::getBool(const std::string& section, const std::string& key, bool def) const
{
    if (!hasKey(section, key))
    {
        remember(section, key, def ? "true" : "false");
        return def;
    }
    const std::string s = mrpt::system::lowerCase(rawValue(section, key));
    bool v = false;
    if (s == "true" || s == "1" || s == "yes" || s == "on")
        v = true;
    else if (s == "false" || s == "0" || s == "no" || s == "off")
        v = false;
    else
        fail(section, key, "not a boolean (true/false)");
    remember(section, key, v ? "true" : "false");
    return v;
}

std::string Config::getChoice(const std::string& section, const std::string& key,
                              const std::string& def, const std::vector<std::string>& allowed) const
{
    const std::string v = getString(section, key, def);
    if (std::find(allowed.begin(), allowed.end(), v) == allowed.end())
        fail(section, key, "not one of: " + joined(allowed));
    return v;
}

std::vector<std::string> Config::getList(const std::string& section, const std::string& key,
                                         const std::vector<std::string>& def) const
{
    if (!hasKey(section, key))
    {
        remember(section, key, joined(def));
        return def;
    }
    std::vector<std::string> out;
    mrpt::system::tokenize(rawValue(section, key), ", \t", out);
    remember(section, key, joined(out));
    return out;
}

std::vector<double> Config::getDoubleList(const std::string& section, const std::string& key,
                                          const std::vector<double>& def) const
{
    std::vector<std::string> defs;
    for (double d : def) defs.push_back(mrpt::format("%.17g", d));
    const auto items = getList(section, key, defs);
    std::vector<double> out;
    for (const auto& s : items)
    {
        char* end = nullptr;
        const double v = std::strtod(s.c_str(), &end);
        if (end == s.c_str() || *end != '\0' || !std::isfinite(v))
            fail(section, key, "item '" + s + "' is not a finite number");
        out.push_back(v);
    }
    return out;
}

void Config::markSectionUsed(const std::string& section) const
{
    whole_sections_.insert(section);
}

void Config::checkAllUsed() const
{
    for (const auto& s : sections())
    {
        if (whole_sections_.count(s)) continue;
        const auto it = used_.find(s);
        if (it == used_.end())
        {
            std::vector<std::string> known;
            for (const auto& kv : used_) known.push_back(kv.first);
            const std::string near = suggestNearest(s, known);
            throw ConfigError(origin_ + ": unknown section [" + s + "]" +
                              (near.empty() ? "" : " (did you mean [" + near + "]?)") +
                              " (sections read: " + joined(known) + ")");
        }
        for (const auto& k : keys(s))
        {
            if (it->second.count(k)) continue;
            std::vector<std::string> known;
            for (const auto& kv : it->second) known.push_back(kv.first);
            const std::string near = suggestNearest(k, known);
            throw ConfigError(origin_ + ": unknown key [" + s + "] " + k + " = '" + rawValue(s, k) +
                              "'" + (near.empty() ? "" : " (did you mean " + near + "?)") +
                              " (keys of this section: " + joined(known) + ")");
        }
    }
}

std::string Config::effective() const
{
    std::ostringstream o;
    for (const auto& [section, kv] : used_)
    {
        o << "[" << section << "]\n";
        for (const auto& [k, v] : kv) o << k << " = " << v << "\n";
        o << "\n";
    }
    return o.str();
}

size_t editDistance(const std::string& a, const std::string& b)
{
    // One row of the dynamic programme: row[j] = distance(a[0..i), b[0..j)).
    std::vector<size_t> row(b.size() + 1);
    for (size_t j = 0; j <= b.size(); ++j) row[j] = j;
    for (size_t i = 1; i <= a.size(); ++i)
    {
        size_t diag = row[0];
        row[0] = i;
        for (size_t j = 1; j <= b.size(); ++j)
        {
            const size_t up = row[j];
            row[j] = std::min({row[j] + 1, row[j - 1] + 1, diag + (a[i - 1] == b[j - 1] ? 0 : 1)});
            diag = up;
        }
    }
    return row[b.size()];
}

std::string suggestNearest(const std::string& name, const std::vector<std::string>& known)
{
    const size_t limit = std::max<size_t>(1, std::min<size_t>(3, name.size() / 4));
    std::string best;
    size_t best_d = limit + 1;
    for (const auto& k : known)
    {
        const size_t d = editDistance(name, k);
        if (d < best_d)
        {
            best_d = d;
            best = k;
        }
    }
    return best;
}

void checkPositive(const Config& c, const std::string& section, const std::string& key, double v)
{
    if (!(v > 0)) c.fail(section, key, "violates " + key + " > 0");
}

void checkNonNegative(const Config& c, const std::string& section, const std::string& key, double v)
{
    if (!(v >= 0)) c.fail(section, key, "violates " + key + " >= 0");
}

void checkRange(const Config& c, const std::string& section, const std::string& key, double v,
                double lo, double hi)
{
    if (!(v >= lo && v <= hi))
        c.fail(section, key, mrpt::format("violates %g <= %s <= %g", lo, key.c_str(), hi));
}

}  // namespace dekf::core
