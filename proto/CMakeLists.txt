# proto/: the DDS types of the fleet, compiled by Cyclone's idlc into C (usable from C++).
idlc_generate(TARGET erz_proto_idl FILES fleet.idl DEFAULT_EXTENSIBILITY final)
# idlc_generate makes an INTERFACE library whose generated .c would be compiled again into every
# consumer; compile it once into a static library instead.
add_library(erz_proto ${ERZ_LIBRARY_KIND} ${CMAKE_CURRENT_BINARY_DIR}/fleet.c)
add_dependencies(erz_proto erz_proto_idl_generate)
target_include_directories(erz_proto PUBLIC ${CMAKE_CURRENT_BINARY_DIR})
target_link_libraries(erz_proto PUBLIC CycloneDDS::ddsc)
