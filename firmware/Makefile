# Host build of the protocol core's, the control loop's and the LOOP device's unit tests: `make -C firmware test`.
# Output goes under the crate's target/ directory, which git ignores.
CC ?= gcc
CFLAGS ?= -std=c99 -pedantic -Wall -Wextra -Werror -Wconversion -Wshadow -O2
BUILD ?= ../target/firmware

LOOP_CORE := ppy_protocol.c ppy_control.c ppy_loop.c
LOOP_HDRS := ppy_protocol.h ppy_control.h ppy_loop.h

test: $(BUILD)/test_protocol $(BUILD)/test_control $(BUILD)/test_loop
	$(BUILD)/test_protocol test/vectors.txt
	$(BUILD)/test_control test/control_vectors.bin
	$(BUILD)/test_loop

$(BUILD)/test_protocol: $(LOOP_CORE) $(LOOP_HDRS) test/test_protocol.c
	mkdir -p $(BUILD)
	$(CC) $(CFLAGS) -I. -o $@ $(LOOP_CORE) test/test_protocol.c -lm

$(BUILD)/test_loop: $(LOOP_CORE) $(LOOP_HDRS) test/test_loop.c
	mkdir -p $(BUILD)
	$(CC) $(CFLAGS) -I. -o $@ $(LOOP_CORE) test/test_loop.c -lm

$(BUILD)/test_control: ppy_control.c ppy_control.h test/test_control.c
	mkdir -p $(BUILD)
	$(CC) $(CFLAGS) -I. -o $@ ppy_control.c test/test_control.c -lm

clean:
	rm -rf $(BUILD)

.PHONY: test clean
