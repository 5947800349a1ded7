#pragma once
/// \file TableText.h
/// Cell text of the tables the apps write (batch summary, RGB-D study): CSV and Markdown.

#include <cmath>
#include <cstdio>
#include <string>

namespace dekf::app::detail
{
/// A CSV field: quoted (quotes doubled, newlines as spaces) when it holds a comma, quote or
/// newline.
inline std::string csvQuote(const std::string& s)
{
    if (s.find_first_of(",\"\n") == std::string::npos) return s;
    std::string q = "\"";
    for (char c : s) q += c == '"' ? std::string("\"\"") : std::string(1, c == '\n' ? ' ' : c);
    return q + "\"";
}

/// A Markdown table cell: '|' escaped, newlines as spaces.
inline std::string mdCell(const std::string& s)
{
    std::string o;
    for (char c : s) o += c == '|' ? std::string("\\|") : std::string(1, c == '\n' ? ' ' : c);
    return o;
}
/// `v` with `decimals` decimals; `missing` when it is not finite (CSV: empty, reports: "n/a").
inline std::string fixedNumber(double v, int decimals, const char* missing)
{
    if (!std::isfinite(v)) return missing;
    char b[64];
    std::snprintf(b, sizeof(b), "%.*f", decimals, v);
    return b;
}

/// `v` exactly, as a C99 hexadecimal float ("nan" and "inf" as such): strtod reads back the same
/// bits (the seed blocks of the 2-D study, the RGB-D study's study_row).
inline std::string exactNumber(double v)
{
    char b[48];
    std::snprintf(b, sizeof(b), "%a", v);
    return b;
}
}  // namespace dekf::app::detail
