within InjectionMoulding;
package Examples "Small demonstrations of the injection unit"
end Examples;
