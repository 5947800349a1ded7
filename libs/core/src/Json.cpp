#include <dekf/core/Json.h>

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <fstream>
#include <sstream>
#include <stdexcept>

namespace dekf::core
{
std::string jsonEscape(const std::string& s)
{
    std::string o = "\"";
    for (char c : s)
    {
        switch (c)
        {
            case '"':
                o += "\\\"";
                break;
            case '\\':
                o += "\\\\";
                break;
            case '\n':
                o += "\\n";
                break;
            case '\t':
                o += "\\t";
                break;
            default:
                if (static_cast<unsigned char>(c) < 0x20)
                {
                    char b[8];
                    std::snprintf(b, sizeof(b), "\\u%04x", c);
                    o += b;
                }
                else
                    o += c;
        }
    }
    return o + "\"";
}

JsonObject& JsonObject::set(const std::string& key, double v)
{
    if (!std::isfinite(v)) return setNull(key);
    char b[40];
    std::snprintf(b, sizeof(b), "%.10g", v);
    items_.emplace_back(key, b);
    order_.emplace_back(key, 0);
    return *this;
}
JsonObject& JsonObject::set(const std::string& key, int64_t v)
{
    items_.emplace_back(key, std::to_string(v));
    order_.emplace_back(key, 0);
    return *this;
}
JsonObject& JsonObject::set(const std::string& key, bool v)
{
    items_.emplace_back(key, v ? "true" : "false");
    order_.emplace_back(key, 0);
    return *this;
}
JsonObject& JsonObject::set(const std::string& key, const std::string& v)
{
    items_.emplace_back(key, jsonEscape(v));
    order_.emplace_back(key, 0);
    return *this;
}
JsonObject& JsonObject::set(const std::string& key, const JsonObject& v)
{
    children_.emplace_back(key, v);
    order_.emplace_back(key, 1);
    return *this;
}
JsonObject& JsonObject::set(const std::string& key, const std::vector<JsonObject>& v)
{
    arrays_.emplace_back(key, v);
    order_.emplace_back(key, 2);
    return *this;
}
JsonObject& JsonObject::setNull(const std::string& key)
{
    items_.emplace_back(key, "null");
    order_.emplace_back(key, 0);
    return *this;
}

std::string JsonObject::dump(int indent, int level) const
{
    const std::string pad(static_cast<size_t>(indent * (level + 1)), ' ');
    const std::string pad_end(static_cast<size_t>(indent * level), ' ');
    std::ostringstream o;
    o << "{\n";
    size_t si = 0, ci = 0, ai = 0;
    for (size_t k = 0; k < order_.size(); ++k)
    {
        o << pad << jsonEscape(order_[k].first) << ": ";
        if (order_[k].second == 0)
            o << items_[si++].second;
        else if (order_[k].second == 1)
            o << children_[ci++].second.dump(indent, level + 1);
        else
        {
            const auto& a = arrays_[ai++].second;
            const std::string pad_item(static_cast<size_t>(indent * (level + 2)), ' ');
            o << "[";
            for (size_t i = 0; i < a.size(); ++i)
                o << (i ? ",\n" : "\n") << pad_item << a[i].dump(indent, level + 2);
            o << (a.empty() ? "]" : "\n" + pad + "]");
        }
        o << (k + 1 < order_.size() ? ",\n" : "\n");
    }
    o << pad_end << "}";
    return o.str();
}

void writeFileAtomic(const std::string& path, const std::string& text)
{
    const std::string tmp = path + ".tmp";
    {
        std::ofstream f(tmp, std::ios::binary | std::ios::trunc);
        if (!f) throw std::runtime_error("cannot write '" + path + "'");
        f << text;
        f.flush();
        if (!f) throw std::runtime_error("error writing '" + path + "'");
    }
    if (std::rename(tmp.c_str(), path.c_str()) != 0)
    {
        std::remove(tmp.c_str());
        throw std::runtime_error("cannot write '" + path + "' (rename failed)");
    }
}

std::string fnv1aHex(const std::string& text)
{
    uint64_t h = 1469598103934665603ull;
    for (const unsigned char c : text)
    {
        h ^= c;
        h *= 1099511628211ull;
    }
    char b[24];
    std::snprintf(b, sizeof(b), "%016llx", static_cast<unsigned long long>(h));
    return b;
}

}  // namespace dekf::core
