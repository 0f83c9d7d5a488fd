# darc's optional compiled plant step and controller kinematics: darc_cli/_native.
#
# Built by `pip install -e .` (scikit-build-core). Every missing prerequisite (no C++ compiler,
# no Pinocchio/Eigen headers, no nanobind) is a warning, not an error: the package installs
# without the extension and darc runs its Python plant (darc --version says which). A compile
# error with everything present is a defect and stops the build; `-Ccmake.define.DARC_NATIVE=OFF`
# skips the extension on purpose.
cmake_minimum_required(VERSION 3.18)
project(darc_native LANGUAGES NONE)

option(DARC_NATIVE "build darc_cli/_native (the compiled plant step)" ON)

function(darc_skip why)
  message(WARNING "darc: the native plant step is not built (${why}); darc will run its Python plant")
endfunction()

if(NOT DARC_NATIVE)
  darc_skip("DARC_NATIVE=OFF")
  return()
endif()

include(CheckLanguage)
check_language(CXX)
if(NOT CMAKE_CXX_COMPILER)
  darc_skip("no C++ compiler")
  return()
endif()
enable_language(CXX)
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.11 COMPONENTS Interpreter Development.Module)
if(NOT Python_FOUND)
  darc_skip("no Python development headers")
  return()
endif()

# Pinocchio's headers and CMake config come from the installed `pin` wheel (cmeel.prefix),
# Eigen's from `cmeel-eigen` in the same prefix; nanobind's config from its wheel.
execute_process(
  COMMAND "${Python_EXECUTABLE}" -c
          "import importlib.metadata as m; print(m.distribution('pin').locate_file('cmeel.prefix'))"
  OUTPUT_VARIABLE DARC_CMEEL_PREFIX OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE _pin_found)
execute_process(
  COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
  OUTPUT_VARIABLE nanobind_ROOT OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE _nb_found)
if(NOT _pin_found EQUAL 0 OR NOT _nb_found EQUAL 0)
  darc_skip("the pin or nanobind package is not installed in the build environment")
  return()
endif()
list(APPEND CMAKE_PREFIX_PATH "${DARC_CMEEL_PREFIX}")
# pinocchioConfig.cmake also requires urdfdom_headers, coal, OpenMP (which the wheel does not all
# ship, and find_dependency failures are fatal), so load only what a header-only use needs: its
# exported targets (pinocchio::pinocchio_headers) over Eigen3::Eigen and Boost::serialization.
set(_pin_targets "${DARC_CMEEL_PREFIX}/lib/cmake/pinocchio/pinocchioTargets.cmake")
find_package(Eigen3 CONFIG QUIET)
find_package(Boost CONFIG QUIET COMPONENTS serialization)
find_package(nanobind CONFIG QUIET)
if(NOT Eigen3_FOUND OR NOT Boost_FOUND OR NOT nanobind_FOUND OR NOT EXISTS "${_pin_targets}")
  darc_skip("Eigen3 ${Eigen3_FOUND}, Boost ${Boost_FOUND}, nanobind ${nanobind_FOUND}, ${_pin_targets} under ${DARC_CMEEL_PREFIX}")
  return()
endif()
include("${_pin_targets}")

# One translation unit, header-only Pinocchio (no link to libpinocchio_*): the templates compile
# slowly (≈ 2 min) but the module depends only on Boost.Serialization, which `import pinocchio`
# has already loaded (so no rpath into a build environment that pip deletes afterwards).
# The README's two installs build one module: an editable install whose module is already in the checkout,
# built from this very source, this file, the same Pinocchio and nanobind, Python ABI and compiler (the
# stamp darc_cli/_native.stamp says so, written only after a build succeeded), keeps it instead of compiling
# the same translation unit again. Any change to one of those rebuilds it.
if(SKBUILD_STATE STREQUAL "editable")
  file(SHA256 "${CMAKE_CURRENT_SOURCE_DIR}/native/darc_native.cpp" _darc_source)
  file(SHA256 "${CMAKE_CURRENT_LIST_FILE}" _darc_cmake)
  execute_process(
    COMMAND "${Python_EXECUTABLE}" -c
            "import importlib.metadata as m; print(m.version('pin'), m.version('nanobind'))"
    OUTPUT_VARIABLE _darc_versions OUTPUT_STRIP_TRAILING_WHITESPACE)
  set(_darc_stamp_text "${_darc_source} ${_darc_cmake} ${_darc_versions} ${Python_SOABI} ${CMAKE_CXX_COMPILER_ID} ${CMAKE_CXX_COMPILER_VERSION}")
  set(_darc_stamp "${CMAKE_CURRENT_SOURCE_DIR}/darc_cli/_native.stamp")
  set(_darc_module "${CMAKE_CURRENT_SOURCE_DIR}/darc_cli/_native.${Python_SOABI}${CMAKE_SHARED_MODULE_SUFFIX}")
  if(EXISTS "${_darc_stamp}" AND EXISTS "${_darc_module}")
    file(READ "${_darc_stamp}" _darc_built_from)
    if(_darc_built_from STREQUAL _darc_stamp_text)
      message(STATUS "darc: darc_cli/_native is up to date (built from this source with this toolchain): kept")
      return()
    endif()
  endif()
  file(WRITE "${CMAKE_CURRENT_BINARY_DIR}/_native.stamp.pending" "${_darc_stamp_text}")
endif()

nanobind_add_module(_native NB_STATIC NOMINSIZE native/darc_native.cpp)  # NOMINSIZE: -O3, not -Os
target_link_libraries(_native PRIVATE pinocchio::pinocchio_headers)
set_target_properties(_native PROPERTIES SKIP_BUILD_RPATH TRUE INSTALL_RPATH "")
if(SKBUILD_STATE STREQUAL "editable")
  # editable.mode = "inplace": the module sits next to the sources it belongs to
  set_target_properties(_native PROPERTIES LIBRARY_OUTPUT_DIRECTORY "${CMAKE_CURRENT_SOURCE_DIR}/darc_cli")
  add_custom_command(TARGET _native POST_BUILD
    COMMAND "${CMAKE_COMMAND}" -E copy "${CMAKE_CURRENT_BINARY_DIR}/_native.stamp.pending" "${_darc_stamp}")
endif()
install(TARGETS _native LIBRARY DESTINATION darc_cli)
