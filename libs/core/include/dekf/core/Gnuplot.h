#pragma once
/// \file Gnuplot.h
/// Plots through gnuplot (Debian package gnuplot-nox), run as a separate process.

#include <string>

namespace dekf::core
{
/// True when a `gnuplot` executable is on the PATH.
bool gnuplotAvailable();

/// Runs `script` with gnuplot; throws std::runtime_error with gnuplot's message on failure.
/// The script is kept as `script_path` so that a user can re-run or edit the plot. With
/// `output` (the file the script's `set output '...'` names), gnuplot writes a temporary that
/// is renamed to `output` when it is done.
void runGnuplot(const std::string& script, const std::string& script_path,
                const std::string& output = "");

}  // namespace dekf::core
