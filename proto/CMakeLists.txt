# proto/: the DDS types of the fleet, compiled by Cyclone's idlc into C (usable from C++).
idlc_generate(TARGET erz_proto_idl FILES fleet.idl DEFAULT_EXTENSIBILITY final)
add_library(erz_proto INTERFACE)
target_link_libraries(erz_proto INTERFACE erz_proto_idl)
