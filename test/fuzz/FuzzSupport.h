#pragma once
/// \file FuzzSupport.h
/// Helpers of the libFuzzer targets (scripts/fuzz.sh): inputs go through files, as the
/// readers under test take paths.

#include <unistd.h>

#include <array>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <fstream>
#include <string>

namespace dekf::fuzz
{
/// A per-process file `name` in $TMPDIR (or /tmp) holding `size` bytes of `data`.
inline std::string writeInput(const std::string& name, const uint8_t* data, size_t size)
{
    const char* tmp = std::getenv("TMPDIR");
    const std::string path = std::string(tmp && *tmp ? tmp : "/tmp") + "/dekf_fuzz_" +
                             std::to_string(::getpid()) + "_" + name;
    std::ofstream f(path, std::ios::binary | std::ios::trunc);
    f.write(reinterpret_cast<const char*>(data), static_cast<std::streamsize>(size));
    return path;
}

/// Splits `data` at the first `n - 1` bytes equal to `sep` into `n` parts (missing ones empty).
template <size_t N>
inline std::array<std::string, N> split(const uint8_t* data, size_t size, char sep)
{
    std::array<std::string, N> parts;
    size_t k = 0;
    for (size_t i = 0; i < size; ++i)
    {
        const char c = static_cast<char>(data[i]);
        if (c == sep && k + 1 < N)
            ++k;
        else
            parts[k] += c;
    }
    return parts;
}
}  // namespace dekf::fuzz
