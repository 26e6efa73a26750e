# Symlinks every .py file of the source package into the build's package dir.
file(GLOB files "${SRC}/*.py")
foreach(f ${files})
  get_filename_component(name ${f} NAME)
  if(NOT EXISTS "${DST}/${name}")
    file(CREATE_LINK "${f}" "${DST}/${name}" SYMBOLIC)
  endif()
endforeach()
